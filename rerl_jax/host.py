"""What the host loops over compiled chunks share: `rerl-jax train` (`cli.run_train`, one run)
and `rerl-jax sweep` (`sweep.host.run_sweep`, a vmapped sweep axis of runs) write the same
metrics row and snapshot per run and chunk, and stop a run by the same finiteness check.

Everything here takes one run's host (numpy) values; a sweep slices run r out first.
"""

from collections.abc import Callable

import numpy as np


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
