"""Sweeps: a hyperparameter grid × seeds trained as one compiled program, sharded over devices.

    rerl-jax sweep --env point_maze --method rerl --seeds 12 --grid 'beta=[0.5,1,2]'
    python -m rerl_jax.sweep --spec experiments/sweeps/ablation_beta_point_maze.json

The cartesian product of the `--grid` axes gives the grid points; each runs with seeds
cfg.seed, cfg.seed + 1, ... (`--seeds K`). The P = points × K runs are one leading *sweep axis*
of the runner states and of the `HParams` pytree; every chunk is one call of
`jit(vmap(trainer.train_chunk_fn))` over it (no Python loop over runs inside the program; the
host loops over chunks, as `rerl-jax train` does), evaluation is `jit(vmap(evaluate_fn))`.

N (`num_regions`) and Z (`top_z`) change shapes: a grid over them allocates the largest value
and sweeps `HParams.active_regions` / `active_top_z` (masking, methods/rerl.py); the per-region
capacity C stays fixed, so N·C grows with N (docs/SWEEPS.md says why).

Sharding: a 1-D `Mesh` over all devices (every host's, after `jax.distributed.initialize()` when
a multi-host launch is detected), the sweep axis split over it with
`NamedSharding(mesh, PartitionSpec("sweep"))`, padded to a multiple of the device count with
copies of the last run whose outputs are dropped. Metrics and evaluations come back replicated
(tiny), so every host can read them; process 0 writes the sweep directory, and the
checkpoints of the runs whose slices live on its devices. A run whose losses or parameters go
NaN / inf is reported once and checkpointed no more; the others go on (docs/SWEEPS.md):

    runs/sweep-<env>-<method>-<YYYYmmdd-HHMMSS>/
      sweep.json       grid, seeds, base config, points, devices, padding, command line
      runs/p00_beta=0.5_s0/ ...   one run directory per grid point × seed (rerl_jax.rundir),
                       checkpoints/ included: eval / play / train --resume work on it
      summary.csv      per grid point: final and area-under-curve eval success, mean ± std
                       over the seeds that did not diverge, and how many diverged
      plots/success.png, plots/<param>.png   eval-success curves with mean ± std bands
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, NamedTuple

import numpy as np
import tyro

from rerl_jax.config import ConfigError, HParams, TrainConfig, validate

USAGE = "usage: rerl-jax sweep --env ENV --method METHOD --seeds K --grid 'NAME=[V1,V2]' ..."
SPEC_DIR = Path(__file__).resolve().parents[1] / "experiments" / "sweeps"
AXIS = "sweep"  # the mesh axis name of the flattened grid × seeds axis

# Static fields swept by allocating the grid's largest value and masking (methods/rerl.py).
MASKED = {"num_regions": "active_regions", "top_z": "active_top_z"}
# Eq. 10 labels (the paper's §4 text swaps the words "diversity" and "hindsight").
PARAM_LABELS = {
    "alpha": "α (Eq. 10: weight of the task distance d(x_z, x*))",
    "beta": "β (Eq. 10: the diversity term is divided by β)",
    "lipschitz": "L (Eq. 9–11: the value term is V / L)",
    "num_regions": "N (regions)", "active_regions": "N (regions)",
    "top_z": "Z (kept trajectories, Eq. 10)", "active_top_z": "Z (kept trajectories, Eq. 10)",
}


# --------------------------------------------------------------------------------------------
# Grids


def hparam_types() -> dict[str, type]:
    """Sweepable fields: every `HParams` field and its Python type (int or float)."""
    names = {"int": int, "float": float}
    return {f.name: names.get(f.type, f.type) for f in dataclasses.fields(HParams)}


def sweepable() -> list[str]:
    return sorted(hparam_types()) + sorted(MASKED)


class Axis(NamedTuple):
    """One `--grid` axis: `name` as given (an HParams field, or num_regions / top_z), the
    HParams `field` it sets, and its values."""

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
    """'NAME=[V1,V2,...]' (brackets optional; `hp.` prefix and dashes allowed) -> Axis."""
    name, sep, raw = item.partition("=")
    name = name.strip().removeprefix("hp.").replace("-", "_")
    if not sep or not name:
        raise ConfigError(f"grid {item!r} is not NAME=[V1,V2,...]")
    types = hparam_types()
    if name in MASKED:
        field, kind = MASKED[name], int
    elif name in types:
        field, kind = name, types[name]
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
    cartesian product of the axes as points; every point is validated (ConfigError names it)."""
    from rerl_jax.train import resolve_method  # noqa: PLC0415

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
        hp = alloc.hp.replace(**{axis.field: value for axis, value in zip(axes, combo,
                                                                            strict=True)})
        try:
            validate(dataclasses.replace(alloc, hp=hp))
        except ConfigError as err:
            label = ",".join(f"{k}={_fmt(v)}" for k, v in params.items())
            raise ConfigError(f"grid point {label}: {err}") from None
        points.append(Point(index, params, hp))
    return alloc, points


# --------------------------------------------------------------------------------------------
# The compiled program


class SweepProgram(NamedTuple):
    """`compile_sweep`'s pieces. Arrays on the sweep axis have a leading axis of `num_slots`
    (= runs padded to a multiple of the device count) and are sharded over `mesh`."""

    trainer: Any  # train.Trainer of the allocated config
    mesh: Any  # jax.sharding.Mesh, 1-D, axis "sweep"
    num_runs: int  # P real runs
    num_slots: int  # P padded to a multiple of the devices
    init: Callable  # (keys (S, 2), hps (S,)) -> runners (S, ...)
    train_chunk: Callable  # (runners, hps) -> (runners, metrics {name: (S, I)}, proposal (S,
    #   ...)); metrics and the latest goal proposal (for goal plots) come back replicated
    evaluate: Callable  # (runners, keys (S, 2), chunk (), hps (S,)) -> EvalResult (S, ...)
    #   replicated; each run's policy acts with its own hyperparameters
    place: Callable  # host pytree with leading axis S -> global arrays sharded on it
    finite: Callable  # pytree (S, ...) -> [bool (S,)] per floating leaf (None for the others):
    #   run r's leaf holds no NaN / inf; replicated


def compile_sweep(cfg: TrainConfig, num_runs: int, *, devices=None,
                  make_train: Callable | None = None) -> SweepProgram:
    """Jitted, sharded `vmap`s of the trainer of `cfg` over a sweep axis of `num_runs`.

    devices: the mesh's devices (default every device of every process); make_train: the
    trainer factory (default `rerl_jax.train.make_train`; tests wrap its functions).
    """
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415
    from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: PLC0415

    if make_train is None:
        from rerl_jax.train import make_train  # noqa: PLC0415
    trainer = make_train(cfg)
    devices = list(jax.devices() if devices is None else devices)
    num_slots = -(-num_runs // len(devices)) * len(devices)
    mesh = Mesh(np.array(devices), (AXIS,))
    sharded = NamedSharding(mesh, PartitionSpec(AXIS))  # leading axis split over devices
    replicated = NamedSharding(mesh, PartitionSpec())
    run = PartitionSpec(AXIS)  # shard_map spec of a pytree with the sweep axis first

    def train_chunk(runners, hps):
        runners, metrics = jax.vmap(trainer.train_chunk_fn)(runners, hps)
        return runners, metrics, getattr(runners, "proposal", {})

    def evaluate(runners, keys, chunk, hps):
        keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, chunk)
        return jax.vmap(trainer.evaluate_fn)(runners, keys, hps)

    def local(fn, in_specs):
        """`fn` on each device's own slice of the sweep axis (shard_map): the runs never talk,
        so no collective enters the program. Left to GSPMD, the vmapped while loops (goal
        kernel, MJX solver) would all-reduce their predicates every trip and top_k would
        all-gather its operand (seen in the compiled HLO)."""
        if not hasattr(jax, "shard_map"):  # older jax: GSPMD propagation from the shardings
            return fn
        # No replication checking: the program has no collectives to check, and the check
        # rejects lax.conds (MJX) whose branches differ only in what varies over devices.
        check = "check_vma" if "check_vma" in inspect.signature(jax.shard_map).parameters else (
            "check_rep")
        return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=PartitionSpec(AXIS),
                             **{check: False})

    def place(tree):
        """Host arrays (leading axis S) -> global arrays; each process fills its own shards."""
        def one(x):
            x = np.asarray(x)
            spec = sharded if x.ndim else replicated
            return jax.make_array_from_callback(x.shape, spec, lambda index: x[index])
        return jax.tree.map(one, tree)

    def finite(tree):
        return [None if x is None else jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
                for x in jax.tree.leaves(_floats(tree), is_leaf=lambda x: x is None)]

    return SweepProgram(
        trainer=trainer, mesh=mesh, num_runs=num_runs, num_slots=num_slots,
        init=jax.jit(local(jax.vmap(trainer.init_fn), (run, run)), out_shardings=sharded),
        # Runner states stay sharded; the per-iteration metrics are gathered (a few floats a run).
        train_chunk=jax.jit(local(train_chunk, (run, run)),
                            out_shardings=(sharded, replicated, replicated), donate_argnums=0),
        evaluate=jax.jit(local(evaluate, (run, run, PartitionSpec(), run)),
                         out_shardings=replicated),
        place=place,
        finite=jax.jit(finite, out_shardings=replicated),
    )


def _floats(tree):
    """The tree with its non-floating leaves (counters, keys) replaced by None."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    return jax.tree.map(lambda x: x if jnp.issubdtype(x.dtype, jnp.inexact) else None, tree)


def local_runs(tree, num_runs: int) -> list[int]:
    """The real runs (< num_runs) whose slice of the sweep axis lives on this process."""
    import jax  # noqa: PLC0415

    leaf = jax.tree.leaves(tree)[0]
    out = set()
    for shard in leaf.addressable_shards:
        start, stop, _ = (shard.index[0] if shard.index else slice(None)).indices(leaf.shape[0])
        out.update(range(start, min(stop, num_runs)))
    return sorted(out)


def run_slice(tree, r: int):
    """Run r's slice of a sweep-axis pytree as host numpy arrays, read from this process's own
    shard of each leaf (only run r's rows are copied; no gather of the whole state)."""
    import jax  # noqa: PLC0415

    def one(x):
        for shard in x.addressable_shards:
            start, stop, _ = (shard.index[0] if shard.index else slice(None)).indices(x.shape[0])
            if start <= r < stop:
                return np.asarray(jax.device_get(shard.data[r - start]))
        raise ValueError(f"run {r}'s slice is not on this process")
    return jax.tree.map(one, tree)


def stack_runs(hps: Sequence[HParams], seeds: Sequence[int], num_slots: int):
    """Host arrays for the sweep axis: (init keys (S, 2), eval keys (S, 2), hps (S,)).

    Run r has the keys `rerl-jax train --seed seeds[r]` uses: PRNGKey(seed) split into an init
    and an eval key (the eval key of chunk c is fold_in(eval key, c)). Slots past the runs
    repeat the last run (padding; their outputs are dropped).
    """
    import jax  # noqa: PLC0415

    order = list(range(len(hps))) + [len(hps) - 1] * (num_slots - len(hps))
    keys = np.stack([np.asarray(jax.random.split(jax.random.PRNGKey(seeds[r]))) for r in order])
    # float32 / int32, as jit traces the Python scalars of a single run's HParams.
    stack = lambda *xs: np.stack([np.asarray(x, jax.dtypes.canonicalize_dtype(  # noqa: E731
        np.asarray(x).dtype)) for x in xs])
    hp = jax.tree.map(stack, *[hps[r] for r in order])
    return keys[:, 0], keys[:, 1], hp


# --------------------------------------------------------------------------------------------
# The command


@dataclasses.dataclass(frozen=True)
class SweepCommand:
    """Train a grid of hyperparameters × seeds as one compiled program over all devices."""

    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")]
    grid: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """An axis NAME=[V1,V2,...], repeatable; the points are the cartesian product. NAME: any
    HParams field (e.g. beta, lipschitz, actor_lr), or num_regions / top_z (allocate the largest,
    mask the rest)."""
    seeds: int = 1
    """Seeds per grid point: cfg.seed, cfg.seed + 1, ..."""
    spec: str | None = None
    """A sweep file (experiments/sweeps/*.json: env, method, seeds, grid, config); flags given
    on the command line override it, --grid axes replace its axes of the same name."""
    sweep_dir: str | None = None
    """Directory to create (must not exist or be empty); default
    runs/sweep-<env>-<method>-<YYYYmmdd-HHMMSS>."""
    checkpoint_every: int = 0
    """Write every run's checkpoint every this many chunks; 0: only after the last chunk."""
    checkpoints: bool = True
    """Write checkpoints into the run directories (--no-checkpoints: none, and the runs can be
    neither evaluated, played nor resumed)."""
    keep_checkpoints: int = 3
    """How many of the newest checkpoints to keep per run."""
    plots: bool = True
    """Draw plots/ when the sweep ends."""
    quiet: bool = False
    """Print only the final summary line (and divergence lines)."""
    argv: Annotated[tuple[str, ...], tyro.conf.Suppress] = ()
    """The command line (recorded in sweep.json and the run directories)."""

    def axes(self) -> list[Axis]:
        return parse_grid(self.grid)


def load_spec(path: str) -> dict:
    """A sweep file: {"env", "method", "seeds", "grid": {name: [values]}, "config": {...}}; a
    bare name is looked up in experiments/sweeps/."""
    file = Path(path)
    if not file.exists() and (SPEC_DIR / f"{path}.json").exists():
        file = SPEC_DIR / f"{path}.json"
    try:
        spec = json.loads(file.read_text())
    except FileNotFoundError:
        raise ConfigError(f"sweep spec {path} not found; known: "
                          f"{', '.join(sorted(p.stem for p in SPEC_DIR.glob('*.json')))}") from None
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"sweep spec {path} is unreadable: {err}") from None
    unknown = sorted(set(spec) - {"env", "method", "seeds", "grid", "config", "description"})
    if unknown:
        raise ConfigError(f"sweep spec {path}: unknown key(s) {unknown}; known: env, method, "
                          "seeds, grid, config, description")
    return spec


def parse_sweep(args: list[str]) -> SweepCommand:
    """Parse `sweep` flags on top of the spec file (if any) and the per-env defaults."""
    import envs  # noqa: PLC0415  (heavy import: only once the command is known)
    from rerl_jax.cli import config_from_dict, env_defaults, peek_flag  # noqa: PLC0415

    maybe_initialize_distributed()
    args = list(args)
    spec_path = peek_flag(args, "--spec")
    spec = load_spec(spec_path) if spec_path else {}
    env = peek_flag(args, "--env") or spec.get("env") or TrainConfig.env
    if env not in envs.names():
        raise ConfigError(f"unknown env {env!r}; known: {', '.join(envs.names())}")
    base = env_defaults(env)
    overrides = dict(spec.get("config", {}))
    if "method" in spec:
        overrides["method"] = spec["method"]
    base = config_from_dict(overrides, base=base)
    default = SweepCommand(cfg=base, seeds=int(spec.get("seeds", 1)))
    command = tyro.cli(SweepCommand, default=default, args=args, prog="rerl-jax sweep")
    # Spec axes first, replaced by command-line axes of the same name.
    spec_grid = [f"{name}=[{','.join(str(v) for v in values)}]"  # "inf" as a string too
                 for name, values in spec.get("grid", {}).items()]
    cli_names = {parse_axis(item).name for item in command.grid}
    grid = tuple(i for i in spec_grid if parse_axis(i).name not in cli_names) + command.grid
    command = dataclasses.replace(command, grid=grid, argv=tuple(args))
    if peek_flag(args, "--num-envs") is None and "num_envs" not in spec.get("config", {}):
        import jax  # noqa: PLC0415

        if jax.default_backend() == "cpu":
            command = dataclasses.replace(
                command, cfg=dataclasses.replace(command.cfg, num_envs=command.cfg.cpu_num_envs))
    if command.seeds < 1:
        raise ConfigError(f"seeds must be an integer >= 1, got {command.seeds}")
    if command.checkpoint_every < 0:
        raise ConfigError("checkpoint-every must be an integer >= 0 (0: only at the end), got "
                          f"{command.checkpoint_every}")
    if command.keep_checkpoints < 1:
        raise ConfigError(f"keep-checkpoints must be an integer >= 1, got "
                          f"{command.keep_checkpoints}")
    from rerl_jax.train import resolve_method  # noqa: PLC0415

    resolve_method(command.cfg)  # unknown method / proposer / learner, or a wrong pair
    validate(command.cfg)
    expand_grid(command.cfg, command.axes())  # every point checked before anything compiles
    root = Path(command.sweep_dir) if command.sweep_dir else None
    if root is not None and root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ConfigError(f"sweep directory {root} is not empty; give a new --sweep-dir")
    envs.make(command.cfg.env, **command.cfg.env_overrides())  # bad overrides fail here
    return command


_DISTRIBUTED = {"initialized": False}


def maybe_initialize_distributed() -> bool:
    """`jax.distributed.initialize()` when a multi-host launch is detected: JAX_COORDINATOR_ADDRESS
    set (with JAX_NUM_PROCESSES / JAX_PROCESS_ID), or a SLURM / Open MPI job of several tasks
    (jax's cluster auto-detection fills in the rest). Must run before JAX touches a device."""
    env = os.environ
    multi = ("JAX_COORDINATOR_ADDRESS" in env or int(env.get("SLURM_NTASKS", "1")) > 1
             or int(env.get("OMPI_COMM_WORLD_SIZE", "1")) > 1)
    if multi and not _DISTRIBUTED["initialized"]:
        import jax  # noqa: PLC0415

        jax.distributed.initialize()
        _DISTRIBUTED["initialized"] = True
    return _DISTRIBUTED["initialized"]


def default_sweep_dir(cfg: TrainConfig) -> Path:
    """runs/sweep-<env>-<method>-<YYYYmmdd-HHMMSS> (relative to the current directory)."""
    return Path("runs") / f"sweep-{cfg.env}-{cfg.method}-{time.strftime('%Y%m%d-%H%M%S')}"


class SweepResult(NamedTuple):
    path: Path | None  # the sweep directory (None on processes other than 0)
    points: list[Point]
    seeds: list[int]
    rows: list[list[list[dict]]]  # [point][seed] -> metric rows, as each run directory's
    summary: list[dict]  # summary.csv's rows
    diverged: list[list[str | None]] = []  # [point][seed] -> what went NaN / inf, or None
    state: Any = None  # the final runner states, sweep axis first (padding slots included)


def run_sweep(command: SweepCommand, *, make_train: Callable | None = None) -> SweepResult:
    """The host loop over compiled chunks of the whole sweep; writes the sweep directory."""
    import jax  # noqa: PLC0415

    from rerl_jax.checkpoint import Checkpointer  # noqa: PLC0415
    from rerl_jax.cli import TrainCommand  # noqa: PLC0415
    from rerl_jax.rundir import CHECKPOINT_DIR, RunDir  # noqa: PLC0415

    maybe_initialize_distributed()
    say = (lambda *a: None) if command.quiet else (lambda *a: print(*a, flush=True))
    writer = jax.process_index() == 0
    alloc, points = expand_grid(command.cfg, command.axes())
    seeds = [command.cfg.seed + k for k in range(command.seeds)]
    runs = [(p, s) for p in points for s in seeds]  # the sweep axis: points major, seeds minor
    program = compile_sweep(alloc, len(runs), make_train=make_train)
    trainer = program.trainer
    devices = program.mesh.devices.ravel()
    say(f"sweep: {len(points)} grid points x {len(seeds)} seeds = {len(runs)} runs on "
        f"{len(devices)} {devices[0].platform} device(s) ({devices[0].device_kind}), "
        f"{program.num_slots - len(runs)} padding; env {alloc.env}, method {alloc.method}")

    root = Path(command.sweep_dir) if command.sweep_dir else default_sweep_dir(alloc)
    run_dirs, names = [], []
    # What `rerl-jax train --resume RUN_DIR` reads back as its host options.
    host_options = {"checkpoint_every": command.checkpoint_every or TrainCommand.checkpoint_every,
                    "keep_checkpoints": command.keep_checkpoints, "plots": command.plots}
    for point, seed in runs:
        names.append(f"p{point.index:02d}_{point.label.replace(',', '_')}_s{seed}")
    if writer:
        _make_sweep_dir(root, command, alloc, points, seeds, len(devices), program.num_slots)
        for (point, seed), name in zip(runs, names, strict=True):
            cfg = dataclasses.replace(alloc, seed=seed, hp=point.hp)
            run_dirs.append(RunDir.create(
                root / "runs" / name, cfg, argv=["sweep", *command.argv],
                extra={"sweep": {"dir": str(root), "point": point.index,
                                 "params": point.params, "seed": seed},
                       "command": host_options}))

    init_keys, eval_keys, hps = stack_runs([p.hp for p, _ in runs], [s for _, s in runs],
                                           program.num_slots)
    init_keys, eval_keys, hps = program.place((init_keys, eval_keys, hps))
    chunks = trainer.num_iterations // alloc.iterations_per_chunk
    steps_per_chunk = trainer.steps_per_iteration * alloc.iterations_per_chunk
    start = time.perf_counter()
    runners = program.init(init_keys, hps)
    total = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(runners))
    say(f"runner state {_size(total / program.num_slots)} a run, "
        f"{_size(total / len(devices))} a device (plus the programs' scratch memory)")
    # Checkpoints: process 0 writes the runs whose slices it holds (all of them on one host).
    ckpts: dict[int, Any] = {}
    if writer and command.checkpoints:
        mine = local_runs(runners, len(runs))
        if len(mine) < len(runs):
            print(f"sweep: checkpoints of {len(runs) - len(mine)} run(s) whose states live on "
                  "other hosts are not written (only process 0 writes; multi-host limitation)",
                  flush=True)
        ckpts = {r: Checkpointer(run_dirs[r].path / CHECKPOINT_DIR,
                                 keep=command.keep_checkpoints) for r in mine}
        say(f"checkpoints: ~{_size(total / program.num_slots)} of disk a run each, newest "
            f"{command.keep_checkpoints} kept, every "
            + (f"{command.checkpoint_every} chunks" if command.checkpoint_every else
               "sweep's end only"))
    diverged: list[str | None] = [None] * len(runs)
    rows: list[list[dict]] = [[] for _ in runs]
    steady_start, rate = None, float("nan")
    for chunk in range(chunks):
        runners, metrics, proposal = program.train_chunk(runners, hps)
        metrics, proposal = jax.device_get((metrics, proposal))
        _check_divergence(runners, metrics, chunk, alloc, program, names, diverged, ckpts)
        evaluated = (chunk + 1) % alloc.eval_every_chunks == 0 or chunk == chunks - 1
        result = None
        if evaluated:  # the chunk number as a global (replicated) array, as multi-host jit wants
            index = program.place(np.int32(chunk))
            result = jax.device_get(program.evaluate(runners, eval_keys, index, hps))
        now = time.perf_counter()
        if chunk == 0:
            steady_start, rate = now, steps_per_chunk / (now - start)
        else:
            rate = steps_per_chunk * chunk / (now - steady_start)
        for r in range(len(runs)):  # the rows `rerl-jax train` writes
            row = {"chunk": chunk + 1, "iteration": (chunk + 1) * alloc.iterations_per_chunk,
                   "env_steps": (chunk + 1) * steps_per_chunk}
            row.update({name: float(values[r, -1]) for name, values in metrics.items()})
            if result is not None:
                row["eval_success"] = float(result.success_rate[r])
                row["eval_final_distance"] = float(result.final_distance[r])
                row["eval_terminated"] = float(result.terminated[r])
            row["wall_clock"] = now - start
            rows[r].append(row)
            if writer:
                run_dirs[r].log(row)
                _snapshot(run_dirs[r], chunk + 1, row, proposal, result, r)
        last = chunk == chunks - 1
        if ckpts and (last or (command.checkpoint_every
                                and (chunk + 1) % command.checkpoint_every == 0)):
            host = {"chunk": chunk + 1, "env_steps": (chunk + 1) * steps_per_chunk,
                    "wall_clock": now - start}  # the counters `rerl-jax train` saves
            for r, ckpt in ckpts.items():
                if diverged[r] is None:  # a diverged run keeps its last good checkpoint
                    ckpt.save(chunk + 1, run_slice(runners, r), host)
        eval_text = (f" | eval {np.mean(result.success_rate[:len(runs)]):.3f}"
                     if result is not None else "")
        eta = (now - steady_start) / max(chunk, 1) * (chunks - chunk - 1)
        success = np.mean(metrics["success"][:len(runs), -1])
        say(f"[{chunk + 1}/{chunks}] {len(runs)} runs x {(chunk + 1) * steps_per_chunk:,} steps"
            f" | {rate * len(runs):,.0f} steps/s | success {success:.3f}{eval_text} | "
            + ("compiling+first chunk" if chunk == 0 else f"ETA {eta:.0f}s"))

    by_point = [[rows[i * len(seeds) + k] for k in range(len(seeds))] for i in range(len(points))]
    bad = [[diverged[i * len(seeds) + k] for k in range(len(seeds))] for i in range(len(points))]
    summary = summarise(points, by_point, bad)
    disk = ""
    if ckpts:
        for ckpt in ckpts.values():
            ckpt.close()
        used = [_disk_usage(c.directory / str(c.latest_step())) for c in ckpts.values()
                if c.latest_step() is not None]
        if used:
            disk = (f"; checkpoints {_size(max(used))} a run each ({_size(sum(used))} for the "
                    f"newest of every run)")
    if writer:
        for run_dir in run_dirs:
            run_dir.close()
        _write_summary(root / "summary.csv", command.axes(), summary)
        if command.plots:
            plot_sweep(root / "plots", alloc, command.axes(), points, by_point)
            _plot_runs(run_dirs, trainer.env, say)
    healthy = [s for s in summary if math.isfinite(s["final_success_mean"])]
    top = max(healthy, key=lambda s: s["final_success_mean"]) if healthy else None
    best = (f"best final eval success {top['final_success_mean']:.3f} at {top['point_label']}"
            if top else "every run diverged")
    failed = sum(d is not None for d in diverged)
    print(f"done: sweep {alloc.env}/{alloc.method}, {len(runs)} runs x "
          f"{chunks * steps_per_chunk:,} env steps in {time.perf_counter() - start:.0f}s; "
          f"{best}" + (f"; {failed} run(s) diverged" if failed else "") + disk
          + f"; sweep directory {root}", flush=True)
    return SweepResult(root if writer else None, points, seeds, by_point, summary, bad, runners)


def _check_divergence(runners, metrics, chunk: int, cfg: TrainConfig, program, names,
                      diverged: list, ckpts: dict) -> None:
    """Mark (and print once) the runs whose losses or parameters went NaN / inf in this chunk:
    the single run's check (`cli.nonfinite_metric`, `checkpoint.first_nonfinite` on the
    learner), run by run on the host; the program goes on for every run."""
    import jax  # noqa: PLC0415

    from rerl_jax.checkpoint import first_nonfinite  # noqa: PLC0415
    from rerl_jax.cli import nonfinite_metric  # noqa: PLC0415

    first_iteration = chunk * cfg.iterations_per_chunk
    params = getattr(runners, "learner", runners)
    prefix = "learner." if hasattr(runners, "learner") else "runner."
    flags = None
    for r, name in enumerate(names):
        if diverged[r] is not None:
            continue
        bad = nonfinite_metric({k: v[r] for k, v in metrics.items()})
        if bad is not None:
            what, index, kind = bad
            what = f"{kind} in {what} at iteration {first_iteration + index + 1}"
        else:
            if flags is None:  # per run, per floating leaf: all finite (a few bools a run)
                flags = [None if f is None else np.asarray(f)
                         for f in jax.device_get(program.finite(params))]
            if all(f is None or f[r] for f in flags):
                continue
            here = r in local_runs(params, len(names))  # else its leaves are on another host
            leaf = first_nonfinite(run_slice(params, r), prefix) if here else None
            what = (f"NaN/inf in parameter {leaf or prefix + '...'} after iteration "
                    f"{first_iteration + cfg.iterations_per_chunk}")
        diverged[r] = what
        ckpt = ckpts.get(r)
        latest = ckpt.latest_step() if ckpt is not None else None
        kept = (f"its last good checkpoint is chunk {latest}" if latest is not None
                else "it has no checkpoint")
        print(f"sweep: run {name} diverged: {what} (chunk {chunk + 1}); the other runs go on, "
              f"no more checkpoints of it ({kept})", flush=True)


def _disk_usage(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def _snapshot(run_dir, chunk: int, row: dict, proposal, result, r: int) -> None:
    """snapshots/chunk_N.npz of run r, as `rerl-jax train` writes them: the chunk's last goal
    proposal (goal plots) and the eval success per goal (heat-map)."""
    arrays = {"env_steps": row["env_steps"], "chunk": chunk}
    for name in ("goals", "anti_goals", "region_ids", "targets"):
        if hasattr(proposal, name):
            arrays[name] = getattr(proposal, name)[r]
    if result is not None:
        arrays["eval_goals"] = result.goals[r]
        arrays["eval_success_per_goal"] = result.success_per_goal[r]
    run_dir.save_snapshot(chunk, arrays)


def _plot_runs(run_dirs, env, say) -> None:
    """Each run directory's own plots (learning curve, goals, heat-map), as after a single run."""
    try:
        from rerl_jax.inspect_run import draw_run_plots  # noqa: PLC0415
    except ImportError:
        return
    for run_dir in run_dirs:
        for problem in draw_run_plots(run_dir.path, env)[1]:
            say(f"plots of {run_dir.path.name}: {problem}")


def _size(num_bytes: float) -> str:
    return f"{num_bytes / 1e9:.2f} GB" if num_bytes >= 1e8 else f"{num_bytes / 1e6:.1f} MB"


def _make_sweep_dir(root: Path, command: SweepCommand, alloc: TrainConfig, points, seeds,
                    num_devices: int, num_slots: int) -> None:
    from rerl_jax.rundir import config_to_dict  # noqa: PLC0415

    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ConfigError(f"sweep directory {root} is not empty; give a new --sweep-dir")
    meta = {
        "grid": {axis.name: list(axis.values) for axis in command.axes()},
        "hp_fields": {axis.name: axis.field for axis in command.axes()},
        "seeds": seeds, "base_config": config_to_dict(alloc),
        "points": [{"index": p.index, "label": p.label, "params": p.params} for p in points],
        "num_runs": len(points) * len(seeds), "num_devices": num_devices,
        "num_slots": num_slots, "command": ["sweep", *command.argv],
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n")
    except OSError as err:
        raise ConfigError(f"cannot write sweep directory {root}: {err.strerror or err}") from None


# --------------------------------------------------------------------------------------------
# Summary and plots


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


def _write_summary(path: Path, axes: Sequence[Axis], summary: list[dict]) -> None:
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
        label = PARAM_LABELS.get(axis.name, axis.name)
        out.append(plot_curves(groups, folder / f"{axis.name}.png", title=f"{title}: {label}"))
    return out


# The `rerl-jax sweep` subcommand: cli.register("sweep", "...", "rerl_jax.sweep") finds these.
parse = parse_sweep


def run(command: SweepCommand) -> int:
    """`run_sweep` as a subcommand: the exit code."""
    run_sweep(command)
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m rerl_jax.sweep ...`: exit code 0, or 2 with one line on stderr."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sweep":
        argv = argv[1:]
    try:
        try:
            command = parse_sweep(argv)
        except ValueError as err:  # envs.make and friends name what is allowed
            raise ConfigError(str(err)) from None
        return run(command)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
