"""The one host loop over compiled chunks, shared by `rerl-jax train` (`cli.run_train`, one run)
and `rerl-jax sweep` (`sweep.loop.run_sweep`, a vmapped sweep axis of runs).

`run_chunks` drives R runs that advance together, one compiled chunk at a time: train,
check every run for NaN / inf, evaluate every `eval_every_chunks`, write each run's metrics row
and snapshot, checkpoint, and stop cleanly on Ctrl-C / SIGTERM (checkpoint, then `RunStopped`).
A single run is the case R = 1, its outputs given a leading run axis of 1 by its caller. The
callers differ only in what a divergence does (a single run stops, exit 3; a sweep marks the run
and goes on) and in what they print.

The row and snapshot helpers take one run's host (numpy) values; the loop slices run r out.
"""

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rerl_jax.types import FALL_FIELDS

EXIT_DIVERGED = 3  # NaN / inf in losses or parameters


class RunStopped(Exception):
    """The run stopped before its end; one-line message, and the process exit code."""

    def __init__(self, message: str, exit_code: int, *, error: bool = True):
        super().__init__(message)
        self.exit_code, self.error = exit_code, error


def chunk_row(chunk: int, iterations_per_chunk: int, steps_per_chunk: int, metrics: dict,
              result, wall_clock: float) -> dict:
    """The metrics.jsonl row after chunk `chunk` (0-based) of one run.

    metrics: {name: (I,)} the chunk's per-iteration values (the row keeps the last);
    result: the run's `EvalResult` (scalars) or None when the chunk was not evaluated."""
    row = {"chunk": chunk + 1, "iteration": (chunk + 1) * iterations_per_chunk,
           "env_steps": (chunk + 1) * steps_per_chunk}
    row.update({name: float(values[-1]) for name, values in metrics.items()})
    if result is not None:
        row["eval_success"] = float(result.success_rate)
        row["eval_final_distance"] = float(result.final_distance)
        row["eval_terminated"] = float(result.terminated)
        row["eval_action_saturation"] = float(result.action_saturation)
        for name in FALL_FIELDS:  # NaN where nothing fell: RunDir.log writes it as null
            row[f"eval_{name}"] = float(getattr(result, name))
    row["wall_clock"] = wall_clock
    return row


def save_snapshot(run_dir, chunk: int, row: dict, proposal, result) -> None:
    """snapshots/chunk_N.npz of one run: the chunk's last goal proposal (goal plots; any of
    goals, anti_goals, region_ids, targets it has) and the eval success per goal (heat-map)."""
    arrays = {"env_steps": row["env_steps"], "chunk": chunk}
    for name in ("goals", "anti_goals", "region_ids", "targets"):
        if proposal is not None and hasattr(proposal, name):
            arrays[name] = np.asarray(getattr(proposal, name))
    if result is not None:
        arrays["eval_goals"] = np.asarray(result.goals)
        arrays["eval_success_per_goal"] = np.asarray(result.success_per_goal)
        arrays["eval_fell_per_goal"] = np.asarray(result.fell_per_goal)
    run_dir.save_snapshot(chunk, arrays)


def nonfinite_metric(metrics: dict) -> tuple[str, int, str] | None:
    """(name, index in the chunk, 'NaN'/'inf') of the first non-finite metric value.

    Per-region statistics (`region<n>/...`) are left out: they are NaN by design while a
    region is still empty."""
    for name, values in metrics.items():
        if name.startswith("region") and "/" in name:
            continue
        values = np.asarray(values, np.float64).reshape(len(values), -1)
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            return name, i, "NaN" if np.isnan(values[i]).any() else "inf"
    return None


def divergence(metrics: dict, chunk: int, iterations_per_chunk: int,
               nonfinite_leaf: Callable[[], str | None]) -> str | None:
    """What went NaN / inf in chunk `chunk` (0-based) of one run, or None if nothing did: the
    first non-finite metric and its iteration, else the first non-finite parameter that
    `nonfinite_leaf()` names (called only when every metric is finite)."""
    first_iteration = chunk * iterations_per_chunk
    bad = nonfinite_metric(metrics)
    if bad is not None:
        name, index, kind = bad
        return f"{kind} in {name} at iteration {first_iteration + index + 1}"
    leaf = nonfinite_leaf()
    if leaf is None:
        return None
    return (f"NaN/inf in parameter {leaf} after iteration "
            f"{first_iteration + iterations_per_chunk}")


# --- the loop --------------------------------------------------------------------------------


@dataclasses.dataclass
class Runs:
    """What `run_chunks` drives: R runs whose compiled functions return a leading run axis.

    train_chunk: state -> (state, metrics {name: (R, I)}, proposal (R, ...) or None), on host;
    evaluate: (state, chunk) -> EvalResult (R, ...) on host (chunk: 0-based, folded into keys);
    parameter_check: state -> (r -> the first non-finite parameter of run r, or None); called
        only when a run's metrics are all finite;
    run_state: (state, r) -> run r's state, as its checkpoint stores it;
    run_dirs: the R run directories this process writes ([] on the other processes);
    checkpoints: {r: Checkpointer} of the runs this process checkpoints.
    """

    names: list[str]
    train_chunk: Callable
    evaluate: Callable
    parameter_check: Callable
    run_state: Callable
    run_dirs: list
    checkpoints: dict


@dataclasses.dataclass
class Schedule:
    """When the loop trains, evaluates and checkpoints (chunks counted from 0)."""

    chunks: int  # chunks in the whole run
    iterations_per_chunk: int
    steps_per_chunk: int  # env steps of one run in one chunk
    eval_every_chunks: int
    checkpoint_every: int  # chunks between checkpoints; 0: the last chunk's only
    start_chunk: int = 0  # > 0 when resuming
    wall_before: float = 0.0  # wall clock of the run before this process (resuming)


@dataclasses.dataclass
class LoopResult:
    state: Any
    rows: list[list[dict]]  # [run] -> the rows this process wrote, in order
    diverged: list[str | None]  # [run] -> what went NaN / inf, or None


def run_chunks(runs: Runs, state, schedule: Schedule, *, stop_on_divergence: bool,
               report: Callable[[int, list[dict], float], None], resume_hint: str,
               say: Callable[[str], None] = print) -> LoopResult:
    """Train `state` from `schedule.start_chunk` to the end; see the module docstring.

    stop_on_divergence: raise RunStopped (exit 3) without saving the diverged chunk (one run),
        or report the run once, checkpoint it no more and go on (a sweep);
    report(chunk, rows, chunk_seconds): called after each chunk (1-based), before the rows are
        written (it may add entries to them, e.g. steps_per_second);
    resume_hint: how to continue after a Ctrl-C / SIGTERM stop (in the message).
    """
    from rerl_jax.progress import StopSignals  # noqa: PLC0415

    s = schedule
    num_runs = len(runs.names)
    rows: list[list[dict]] = [[] for _ in range(num_runs)]
    diverged: list[str | None] = [None] * num_runs
    start = time.perf_counter()
    with StopSignals() as stop:
        for chunk in range(s.start_chunk, s.chunks):
            chunk_start = time.perf_counter()
            new_state, metrics, proposal = runs.train_chunk(state)
            _check_runs(runs, new_state, metrics, chunk, s, diverged, stop_on_divergence, say)
            state = new_state
            last = chunk == s.chunks - 1
            result = None
            if (chunk + 1) % s.eval_every_chunks == 0 or last:
                result = runs.evaluate(state, chunk)
            wall_clock = s.wall_before + time.perf_counter() - start
            chunk_rows = [chunk_row(chunk, s.iterations_per_chunk, s.steps_per_chunk,
                                    {name: values[r] for name, values in metrics.items()},
                                    _run_of(result, r), wall_clock) for r in range(num_runs)]
            report(chunk + 1, chunk_rows, time.perf_counter() - chunk_start)
            for r, row in enumerate(chunk_rows):
                rows[r].append(row)
            for r, run_dir in enumerate(runs.run_dirs):
                run_dir.log(chunk_rows[r])
                save_snapshot(run_dir, chunk + 1, chunk_rows[r], _run_of(proposal, r),
                              _run_of(result, r))
            if (last or stop.requested or (s.checkpoint_every
                                           and (chunk + 1) % s.checkpoint_every == 0)):
                host = {"chunk": chunk + 1, "env_steps": (chunk + 1) * s.steps_per_chunk,
                        "wall_clock": wall_clock}
                for r, ckpt in runs.checkpoints.items():
                    if diverged[r] is None:  # a diverged run keeps its last good checkpoint
                        ckpt.save(chunk + 1, runs.run_state(state, r), host)
            if stop.requested and not last:
                saved = (f"checkpoint saved; continue with: {resume_hint}" if runs.checkpoints
                         else "no checkpoints are written, so it cannot be continued")
                raise RunStopped(f"stopped by {stop.name} after chunk {chunk + 1}/{s.chunks}: "
                                 + saved, stop.exit_code, error=False)
    return LoopResult(state, rows, diverged)


def _check_runs(runs: Runs, state, metrics: dict, chunk: int, s: Schedule, diverged: list,
                stop_on_divergence: bool, say) -> None:
    """Mark the runs whose losses or parameters went NaN / inf in this chunk; see run_chunks."""
    leaf_of = None
    for r, name in enumerate(runs.names):
        if diverged[r] is not None:
            continue

        def nonfinite_leaf(r=r):
            nonlocal leaf_of
            leaf_of = leaf_of or runs.parameter_check(state)  # one device read a chunk
            return leaf_of(r)

        what = divergence({k: v[r] for k, v in metrics.items()}, chunk,
                          s.iterations_per_chunk, nonfinite_leaf)
        if what is None:
            continue
        diverged[r] = what
        ckpt = runs.checkpoints.get(r)
        latest = ckpt.latest_step() if ckpt is not None else None
        if stop_on_divergence:
            kept = (f"the last good checkpoint is {ckpt.directory / str(latest)} (chunk "
                    f"{latest})" if latest is not None else "there is no checkpoint")
            raise RunStopped(f"training diverged: {what} (chunk {chunk + 1}); stopped without "
                             f"saving it; {kept}; lower the learning rates or check the config",
                             EXIT_DIVERGED)
        kept = (f"its last good checkpoint is chunk {latest}" if latest is not None
                else "it has no checkpoint")
        say(f"sweep: run {name} diverged: {what} (chunk {chunk + 1}); the other runs go on, "
            f"no more checkpoints of it ({kept})")


def _run_of(tree, r: int):
    """Run r's slice of a host pytree with the run axis first (None stays None)."""
    import jax  # noqa: PLC0415

    return None if tree is None else jax.tree.map(lambda x: x[r], tree)
