"""Sweeps: a hyperparameter grid × seeds trained as one compiled program, sharded over devices.

    rerl-jax sweep --env point_maze --method rerl --seeds 12 --grid 'rerl.beta=[0.5,1,2]'
    python -m rerl_jax.sweep --spec experiments/sweeps/ablation_beta_point_maze.json

The cartesian product of the `--grid` axes gives the grid points; each runs with seeds
cfg.seed, cfg.seed + 1, ... (`--seeds K`). The P = points × K runs are one leading *sweep axis*
of the runner states and of the `HParams` pytree; every chunk is one call of
`jit(vmap(trainer.train_chunk_fn))` over it (no Python loop over runs inside the program; the
host loops over chunks, as `rerl-jax train` does), evaluation is `jit(vmap(evaluate_fn))`.

N (`num_regions`) and Z (`top_z`) change shapes: a grid over them allocates the largest value
and sweeps `HParams.rerl.active_regions` / `active_top_z` (masking, methods/rerl.py); the per-region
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

Modules, one job each: `grid` (axes and points), `program` (the vmapped, sharded program),
`command` (flags, spec files, entry points), `loop` (the host loop), `report` (summary, plots).
"""

from rerl_jax.sweep.command import (
    SPEC_DIR,
    SweepCommand,
    default_sweep_dir,
    load_spec,
    main,
    maybe_initialize_distributed,
    parse,
    parse_sweep,
    run,
)
from rerl_jax.sweep.grid import (
    MASKED,
    PARAM_LABELS,
    Axis,
    Point,
    expand_grid,
    hparam_types,
    parse_axis,
    parse_grid,
    sweepable,
)
from rerl_jax.sweep.loop import SweepResult, run_sweep
from rerl_jax.sweep.program import (
    AXIS,
    SweepProgram,
    compile_sweep,
    local_runs,
    run_slice,
    stack_runs,
)
from rerl_jax.sweep.report import SUMMARY_COLUMNS, final_and_auc, plot_sweep, summarise

__all__ = ["AXIS", "MASKED", "PARAM_LABELS", "SPEC_DIR", "SUMMARY_COLUMNS", "Axis", "Point",
           "SweepCommand", "SweepProgram", "SweepResult", "compile_sweep", "default_sweep_dir",
           "expand_grid", "final_and_auc", "hparam_types", "load_spec", "local_runs", "main",
           "maybe_initialize_distributed", "parse", "parse_axis", "parse_grid", "parse_sweep",
           "plot_sweep", "run", "run_slice", "run_sweep", "stack_runs", "summarise", "sweepable"]
