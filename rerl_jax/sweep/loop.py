"""A sweep around the shared host loop: build the grid and the compiled program, create the sweep
and run directories, drive the runs through `host.run_chunks` (the loop `rerl-jax train` uses:
the same rows, snapshots, checkpoints and clean stop; a diverged run is marked and the others go
on), then the summary and plots."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rerl_jax.config import ConfigError, TrainConfig
from rerl_jax.host import Runs, Schedule, run_chunks
from rerl_jax.sweep.command import SweepCommand, default_sweep_dir, maybe_initialize_distributed
from rerl_jax.sweep.grid import Point, expand_grid
from rerl_jax.sweep.program import compile_sweep, local_runs, run_slice, stack_runs
from rerl_jax.sweep.report import plot_sweep, summarise, write_summary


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

    from rerl_jax.checkpoint import Checkpointer, first_nonfinite  # noqa: PLC0415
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
    def train_chunk(state):
        state, metrics, proposal = program.train_chunk(state, hps)
        metrics, proposal = jax.device_get((metrics, proposal))
        return state, metrics, proposal

    def evaluate(state, chunk):  # the chunk number as a global (replicated) array, as
        index = program.place(np.int32(chunk))  # multi-host jit wants
        return jax.device_get(program.evaluate(state, eval_keys, index, hps))

    def parameter_check(state):
        """Whether each run's parameters are finite, read once (a few bools a run); the name
        of the first bad leaf from the run's own slice when it lives on this process."""
        params = getattr(state, "learner", state)
        prefix = "learner." if hasattr(state, "learner") else "runner."
        flags = [None if f is None else np.asarray(f)
                 for f in jax.device_get(program.finite(params))]

        def leaf(r: int) -> str | None:
            if all(f is None or f[r] for f in flags):
                return None
            here = r in local_runs(params, len(runs))  # else its leaves are on another host
            return (first_nonfinite(run_slice(params, r), prefix) if here else None) or (
                prefix + "...")
        return leaf

    clock = {"steady_start": None}

    def report(chunk: int, chunk_rows: list[dict], seconds: float) -> None:
        now = time.perf_counter()
        if chunk == 1:
            clock["steady_start"] = now
            rate, eta_text = steps_per_chunk / seconds, "compiling+first chunk"
        else:
            steady = now - clock["steady_start"]
            rate = steps_per_chunk * (chunk - 1) / steady
            eta_text = f"ETA {steady / (chunk - 1) * (chunks - chunk):.0f}s"
        evals = [row["eval_success"] for row in chunk_rows if "eval_success" in row]
        eval_text = f" | eval {np.mean(evals):.3f}" if evals else ""
        success = np.mean([row["success"] for row in chunk_rows])
        say(f"[{chunk}/{chunks}] {len(runs)} runs x {chunk * steps_per_chunk:,} steps"
            f" | {rate * len(runs):,.0f} steps/s | success {success:.3f}{eval_text} | "
            + eta_text)

    loop_runs = Runs(names=names, train_chunk=train_chunk, evaluate=evaluate,
                     parameter_check=parameter_check, run_state=run_slice, run_dirs=run_dirs,
                     checkpoints=ckpts)
    schedule = Schedule(chunks, alloc.iterations_per_chunk, steps_per_chunk,
                        alloc.eval_every_chunks, command.checkpoint_every if ckpts else 0)
    try:
        result = run_chunks(loop_runs, runners, schedule, stop_on_divergence=False,
                            report=report, say=lambda text: print(text, flush=True),
                            resume_hint="rerl-jax train --resume RUN_DIR, for each run "
                                        f"directory under {root / 'runs'}")
    finally:
        for ckpt in ckpts.values():
            ckpt.close()
        for run_dir in run_dirs:
            run_dir.close()
    runners, rows, diverged = result.state, result.rows, result.diverged  # one per real run

    by_point = [[rows[i * len(seeds) + k] for k in range(len(seeds))] for i in range(len(points))]
    bad = [[diverged[i * len(seeds) + k] for k in range(len(seeds))] for i in range(len(points))]
    summary = summarise(points, by_point, bad)
    disk = ""
    if ckpts:
        used = [_disk_usage(c.directory / str(c.latest_step())) for c in ckpts.values()
                if c.latest_step() is not None]
        if used:
            disk = (f"; checkpoints {_size(max(used))} a run each ({_size(sum(used))} for the "
                    f"newest of every run)")
    if writer:
        write_summary(root / "summary.csv", command.axes(), summary)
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


def _disk_usage(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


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
