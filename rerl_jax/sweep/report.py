"""A sweep's results: final and area-under-curve eval success per grid point (summary.csv) and
the curves per point and per swept parameter (plots/)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rerl_jax.config import TrainConfig
from rerl_jax.sweep.grid import PARAM_LABELS, Axis, Point, _fmt


def final_and_auc(rows: list[dict], y: str = "eval_success") -> tuple[float, float]:
    """(last evaluation, area under the evaluation curve / its env-step span): the AUC is the
    trapezoid over the evaluated chunks, so 1.0 means success 1 at every evaluation."""
    points = [(r["env_steps"], r[y]) for r in rows if y in r and math.isfinite(r[y])]
    if not points:
        return float("nan"), float("nan")
    x, v = map(np.asarray, zip(*points, strict=True))
    if len(x) == 1:
        return float(v[-1]), float(v[-1])
    area = float(np.sum((v[1:] + v[:-1]) / 2 * np.diff(x)))
    return float(v[-1]), area / float(x[-1] - x[0])


def summarise(points: Sequence[Point], by_point, diverged=None) -> list[dict]:
    """summary.csv rows: per point, final and AUC eval success, mean ± std (ddof 0) over the
    seeds that did not diverge (`diverged[point][seed]` not None; NaN if every seed did), and
    the number of diverged seeds."""
    out = []
    for i, (point, seed_rows) in enumerate(zip(points, by_point, strict=True)):
        bad = [False] * len(seed_rows) if diverged is None else [d is not None
                                                                 for d in diverged[i]]
        kept = [final_and_auc(r) for r, b in zip(seed_rows, bad, strict=True) if not b]
        finals, aucs = (np.asarray(v) for v in zip(*kept, strict=True)) if kept else ([], [])
        stat = lambda fn, v: float(fn(v)) if len(v) else float("nan")  # noqa: E731
        out.append({"point": point.index, "point_label": point.label, **point.params,
                    "seeds": len(seed_rows), "diverged": sum(bad),
                    "final_success_mean": stat(np.mean, finals),
                    "final_success_std": stat(np.std, finals),
                    "auc_success_mean": stat(np.mean, aucs),
                    "auc_success_std": stat(np.std, aucs)})
    return out


SUMMARY_COLUMNS = ("final_success_mean", "final_success_std", "auc_success_mean",
                   "auc_success_std")


def write_summary(path: Path, axes: Sequence[Axis], summary: list[dict]) -> None:
    columns = ["point", "point_label", *(a.name for a in axes), "seeds", "diverged",
               *SUMMARY_COLUMNS]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(summary)


def plot_sweep(folder: Path, cfg: TrainConfig, axes: Sequence[Axis], points, by_point) -> list:
    """plots/success.png (a curve per grid point) and plots/<param>.png per swept parameter (a
    curve per value, runs pooled over the other axes' values and the seeds); mean ± std bands."""
    from rerl_jax.plots import plot_curves  # noqa: PLC0415

    folder.mkdir(parents=True, exist_ok=True)
    title = f"{cfg.env} / {cfg.method}"
    out = [plot_curves({p.label: runs for p, runs in zip(points, by_point, strict=True)},
                       folder / "success.png", title=f"{title}: eval success per grid point")]
    for axis in axes:
        groups = {f"{axis.name}={_fmt(v)}": [run for p, runs in zip(points, by_point, strict=True)
                                             if p.params[axis.name] == v for run in runs]
                  for v in axis.values}
        label = PARAM_LABELS.get(axis.field, axis.name)
        out.append(plot_curves(groups, folder / f"{axis.name}.png", title=f"{title}: {label}"))
    return out
