"""Sweep grids: `--grid NAME=[V1,V2,...]` axes, their cartesian product as points, each point's
`HParams` (N and Z by allocating the largest value and masking the rest)."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from typing import NamedTuple

from rerl_jax.config import (
    HPARAM_ALIASES,
    ConfigError,
    HParams,
    TrainConfig,
    hparam_paths,
)

# Static fields swept by allocating the grid's largest value and masking (methods/rerl.py).
MASKED = {"num_regions": "rerl.active_regions", "top_z": "rerl.active_top_z"}
# Eq. 10 labels (the paper's §4 text swaps the words "diversity" and "hindsight").
PARAM_LABELS = {  # by the HParams path an axis sets
    "rerl.alpha": "α (Eq. 10: weight of the task distance d(x_z, x*))",
    "rerl.beta": "β (Eq. 10: the diversity term is divided by β)",
    "rerl.lipschitz": "L (Eq. 9–11: the value term is V / L)",
    "rerl.active_regions": "N (regions)",
    "rerl.active_top_z": "Z (kept trajectories, Eq. 10)",
}


# --------------------------------------------------------------------------------------------
# Grids


def hparam_types() -> dict[str, type]:
    """Sweepable fields: every `HParams` leaf by dotted path and its Python type (int or
    float)."""
    return {path: type(HParams().get(path)) for path in hparam_paths()}


def sweepable() -> list[str]:
    return sorted(hparam_types()) + sorted(MASKED)


class Axis(NamedTuple):
    """One `--grid` axis: `name` as given (an HParams path such as rerl.beta, an old flat name
    such as beta, or num_regions / top_z), the HParams path `field` it sets, and its values."""

    name: str
    field: str
    values: tuple


def _parse_value(name: str, raw: str, kind: type):
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"grid {name}: cannot parse value {raw!r} as a number") from None
    if kind is int:
        if not value.is_integer():
            raise ConfigError(f"grid {name}: values must be integers, got {raw!r}")
        return int(value)
    return value


def parse_axis(item: str) -> Axis:
    """'NAME=[V1,V2,...]' (brackets optional; `hp.` prefix and dashes allowed; NAME a dotted
    HParams path or an old flat name, `HPARAM_ALIASES`) -> Axis."""
    name, sep, raw = item.partition("=")
    name = name.strip().removeprefix("hp.").replace("-", "_")
    if not sep or not name:
        raise ConfigError(f"grid {item!r} is not NAME=[V1,V2,...]")
    types = hparam_types()
    if name in MASKED:
        field, kind = MASKED[name], int
    elif HPARAM_ALIASES.get(name, name) in types:
        field = HPARAM_ALIASES.get(name, name)
        kind = types[field]
    elif name in {f.name for f in dataclasses.fields(TrainConfig)}:
        raise ConfigError(
            f"grid {name}: a static field (it fixes shapes or code paths of the compiled "
            f"program) cannot be swept; sweepable: {', '.join(sweepable())}")
    else:
        raise ConfigError(f"grid {name}: unknown field; sweepable: {', '.join(sweepable())}")
    raw = raw.strip()
    if raw.startswith("[") and raw.endswith("]"):
        raw = raw[1:-1]
    parts = [p.strip() for p in raw.split(",")]
    if not raw.strip() or any(not p for p in parts):
        raise ConfigError(f"grid {name}: empty list or empty value in {item!r}; "
                          "give NAME=[V1,V2,...]")
    values = tuple(_parse_value(name, p, kind) for p in parts)
    if len(set(values)) != len(values):
        raise ConfigError(f"grid {name}: repeated value in {list(values)}")
    return Axis(name, field, values)


def parse_grid(items: Sequence[str]) -> list[Axis]:
    """Axes of `--grid` items; an HParams field set by two axes is an error."""
    axes = [parse_axis(item) for item in items]
    fields = [axis.field for axis in axes]
    for axis in axes:
        if fields.count(axis.field) > 1:
            raise ConfigError(f"grid {axis.name}: hp.{axis.field} is swept by more than one "
                              "--grid axis")
    return axes


class Point(NamedTuple):
    """One grid point: its values by axis name and the HParams it runs with."""

    index: int
    params: dict
    hp: HParams

    @property
    def label(self) -> str:
        return ",".join(f"{k}={_fmt(v)}" for k, v in self.params.items()) or "base"


def _fmt(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def expand_grid(cfg: TrainConfig, axes: Sequence[Axis]) -> tuple[TrainConfig, list[Point]]:
    """The allocated config (num_regions / top_z raised to their grids' maxima) and the
    cartesian product of the axes as points; every point is checked as make_train checks a run
    (`train.check_config`; the ConfigError names the point)."""
    from rerl_jax.train import check_config, resolve_method  # noqa: PLC0415

    uses_regions = resolve_method(cfg)[0].uses_regions
    alloc = cfg
    for axis in axes:
        if axis.field in MASKED.values() and not uses_regions:
            raise ConfigError(f"grid {axis.name}: method {cfg.method!r} has no regions "
                              "(one plain buffer), so N and Z cannot be swept")
        if axis.name in MASKED:
            if min(axis.values) < 1:
                raise ConfigError(f"grid {axis.name}: values must be >= 1, got "
                                  f"{list(axis.values)}")
            alloc = dataclasses.replace(alloc, **{axis.name: max(axis.values)})
    points = []
    for index, combo in enumerate(itertools.product(*(axis.values for axis in axes))):
        params = {axis.name: value for axis, value in zip(axes, combo, strict=True)}
        hp = alloc.hp.set(**{axis.field: value for axis, value in zip(axes, combo,
                                                                        strict=True)})
        try:
            check_config(dataclasses.replace(alloc, hp=hp))  # validate, and the method's checks
        except ConfigError as err:
            label = ",".join(f"{k}={_fmt(v)}" for k, v in params.items())
            raise ConfigError(f"grid point {label}: {err}") from None
        points.append(Point(index, params, hp))
    return alloc, points
