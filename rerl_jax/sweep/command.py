"""The `rerl-jax sweep` command: its flags, sweep spec files, parsing on top of the per-env
defaults, and the entry points `cli.register` finds (`parse`, `run`) and `python -m
rerl_jax.sweep` runs (`main`)."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Annotated

import tyro

from rerl_jax.config import ConfigError, TrainConfig, validate
from rerl_jax.host import RunStopped
from rerl_jax.sweep.grid import Axis, expand_grid, parse_axis, parse_grid

SPEC_DIR = Path(__file__).resolve().parents[2] / "experiments" / "sweeps"


@dataclasses.dataclass(frozen=True)
class SweepCommand:
    """Train a grid of hyperparameters × seeds as one compiled program over all devices."""

    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")]
    grid: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """An axis NAME=[V1,V2,...], repeatable; the points are the cartesian product. NAME: any
    HParams field by dotted path (e.g. rerl.beta, ddpg.actor_lr, gamma; the old flat names such
    as beta still work), or num_regions / top_z (allocate the largest, mask the rest)."""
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
    from rerl_jax.cli import config_from_dict, env_defaults, new_hparam_flags, peek_flag  # noqa: PLC0415

    maybe_initialize_distributed()
    args = new_hparam_flags(args)
    spec_path = peek_flag(args, "--spec")
    spec = load_spec(spec_path) if spec_path else {}
    env = peek_flag(args, "--env") or spec.get("env") or TrainConfig.env
    if env not in envs.names():
        raise ConfigError(f"unknown env {env!r}; known: {', '.join(envs.names())}")
    overrides = dict(spec.get("config", {}))
    method = peek_flag(args, "--method") or spec.get("method") or overrides.get("method")
    learner = peek_flag(args, "--learner") or overrides.get("learner")
    base = env_defaults(env, method, learner)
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


# The `rerl-jax sweep` subcommand: cli.register("sweep", "...", "rerl_jax.sweep") finds these.
parse = parse_sweep


def run(command: SweepCommand) -> int:
    """`run_sweep` as a subcommand: the exit code."""
    from rerl_jax.sweep.loop import run_sweep  # noqa: PLC0415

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
    except RunStopped as err:
        print(f"error: {err}" if err.error else str(err), file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130

