"""Command line: `rerl-jax COMMAND ...` (also `python -m rerl_jax COMMAND ...`).

Commands: train (or train --resume RUN_DIR), eval RUN_DIR, play RUN_DIR, plot RUN_DIR...;
`register` adds more (sweep). Per-env defaults come from experiments/configs/<env>.json; any
config field can be given as a flag (`--hp.ddpg.actor-lr 1e-3`, `--num-regions 3`; the flat
hyperparameter names of before, `--hp.actor-lr`, still work;
`rerl-jax train --help` lists them all). Bad input ends with one line on stderr and exit code
2; docs/RUNS.md lists every exit code and what a run directory holds.
"""

import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from rerl_jax.config import HPARAM_ALIASES, ConfigError, TrainConfig, config_from_dict, validate
from rerl_jax.host import EXIT_DIVERGED, RunStopped  # noqa: F401  (callers and tests use them)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "experiments" / "configs"


@dataclasses.dataclass(frozen=True)
class TrainCommand:
    """Train one run into a run directory; prints the device, progress and eval success."""

    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")]
    run_dir: str | None = None
    """Run directory to create (must not exist or be empty); default
    runs/<env>-<method>-<YYYYmmdd-HHMMSS>."""
    resume: str | None = None
    """Continue the run in this directory from its latest checkpoint (flags must agree with
    its config.json)."""
    checkpoint_every: int = 5
    """Write a checkpoint every this many chunks (and always after the last chunk, on
    Ctrl-C / SIGTERM, and once before the first chunk)."""
    keep_checkpoints: int = 3
    """How many of the newest checkpoints to keep."""
    plots: bool = True
    """Draw plots/ (learning curve, goals, success heat-map) when the run ends."""
    quiet: bool = False
    """Print only the final summary line."""
    argv: Annotated[tuple[str, ...], tyro.conf.Suppress] = ()
    """The command line (recorded in config.json)."""


def env_defaults(env: str, method: str | None = None, learner: str | None = None) -> TrainConfig:
    """TrainConfig with the per-env defaults of experiments/configs/<env>.json applied.

    The file's "off_policy" object holds fields only off-policy learners take (n_step, which PPO
    rejects) or settings measured only off-policy: it is applied on top when the run's learner
    — `learner`, else `method`'s (default TrainConfig's) — learns from the memories, and left
    out for PPO. Its "on_policy" object is the same for PPO learners (e.g. `rerl_ppo`'s reward
    on point_maze). A method section (`rerl`, `hgg`, `goalgan`: `METHOD_SECTIONS`) in either,
    or in an `hp` object anywhere in the file (`hp.rerl.target_share`), reaches only the
    methods that read that section, so `her` on point_maze takes the 10-step targets but not
    rerl's reward, and `goalgan`'s config.json does not carry rerl's target share. An unknown
    method or learner leaves both objects out (resolving the method then says what is
    wrong)."""
    path = CONFIG_DIR / f"{env}.json"
    cfg = TrainConfig(env=env)
    if not path.exists():
        return cfg
    from rerl_jax.train import LEARNERS, METHOD_SECTIONS, resolve_method  # noqa: PLC0415

    values = json.loads(path.read_text())
    parts = {kind: values.pop(name, {}) for name, kind in LEARNER_PARTS.items()}
    # The file as a whole once, only to learn the run's method and learner (the file may name
    # them); names resolve_method refuses take no learner object (parse_train reports them).
    run = config_from_dict({**values, "env": env}, base=cfg, where=path.name)
    run = dataclasses.replace(run, method=method or run.method, learner=learner or run.learner)
    try:
        run_method, run_learner = resolve_method(run)
        section, kind_taken = run_method.config_section, LEARNERS[run_learner]
    except ConfigError:
        section = kind_taken = None
    cfg = config_from_dict({**_hp_for_method(values, section), "env": env}, base=cfg,
                           where=path.name)
    for name, kind in LEARNER_PARTS.items():
        if kind != kind_taken or not parts[kind]:
            continue
        part = {key: value for key, value in parts[kind].items()
                if key not in METHOD_SECTIONS or key == section}
        cfg = config_from_dict(_hp_for_method(part, section), base=cfg,
                               where=f"{path.name} {name}")
    return cfg


# An env file's objects that only one kind of learner (rerl_jax.train.LEARNERS' values) takes.
LEARNER_PARTS = {"off_policy": "ddpg", "on_policy": "ppo"}


def _hp_for_method(values: dict, section: str | None) -> dict:
    """values with its `hp` object's method sections (METHOD_SECTIONS) other than `section`
    left out: a traced setting of one method family (`hp.rerl.target_share`) reaches no
    other method's config."""
    from rerl_jax.train import METHOD_SECTIONS  # noqa: PLC0415

    if not isinstance(values.get("hp"), dict):
        return values
    hp = {key: value for key, value in values["hp"].items()
          if key not in METHOD_SECTIONS or key == section}
    return {**values, "hp": hp}


def peek_flag(args: Sequence[str], flag: str) -> str | None:
    """The value of `flag` in `args` (`--flag V` or `--flag=V`), before tyro parses them."""
    for i, arg in enumerate(args):
        if arg == flag and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def new_hparam_flags(args: Sequence[str]) -> list[str]:
    """`--hp.OLD-NAME` flags (HParams before it had sections, `HPARAM_ALIASES`) rewritten to
    their dotted paths: `--hp.actor-lr 1e-3` -> `--hp.ddpg.actor-lr 1e-3`."""
    out = []
    for arg in args:
        flag, sep, value = arg.partition("=")
        old = flag.removeprefix("--hp.").replace("-", "_")
        if flag.startswith("--hp.") and old in HPARAM_ALIASES:
            arg = "--hp." + HPARAM_ALIASES[old].replace("_", "-") + sep + value
        out.append(arg)
    return out


def config_conflicts(saved: TrainConfig, given: TrainConfig) -> list[str]:
    """'field: run has A, flags give B' for every field where two configs differ."""
    from rerl_jax.rundir import config_to_dict, flatten_dict  # noqa: PLC0415

    a, b = flatten_dict(config_to_dict(saved)), flatten_dict(config_to_dict(given))
    return [f"{name}: run has {a.get(name)!r}, flags give {b.get(name)!r}"
            for name in sorted(set(a) | set(b)) if a.get(name) != b.get(name)]


def _check_host_options(command: TrainCommand) -> None:
    for name in ("checkpoint_every", "keep_checkpoints"):
        value = getattr(command, name)
        if value < 1:
            raise ConfigError(f"{name.replace('_', '-')} must be an integer >= 1, got {value}")


def parse_train(args: list[str]) -> TrainCommand:
    """Parse `train` flags on top of the per-env defaults (or, with --resume, on top of the
    run's own config.json, which the flags may repeat but not change)."""
    import envs  # noqa: PLC0415  (heavy import: only once the command is known)

    argv = ("rerl-jax", "train", *args)
    args = new_hparam_flags(args)
    resume = peek_flag(args, "--resume")
    if resume is not None:
        return _parse_resume(args, resume, argv)
    env = peek_flag(args, "--env") or TrainConfig.env
    if env not in envs.names():
        raise ConfigError(f"unknown env {env!r}; known: {', '.join(envs.names())}")
    method, learner = peek_flag(args, "--method"), peek_flag(args, "--learner")
    default = TrainCommand(cfg=env_defaults(env, method, learner))
    command = tyro.cli(TrainCommand, default=default, args=args, prog="rerl-jax train")
    if peek_flag(args, "--num-envs") is None:
        import jax  # noqa: PLC0415

        if jax.default_backend() == "cpu":
            cfg = dataclasses.replace(command.cfg, num_envs=command.cfg.cpu_num_envs)
            command = dataclasses.replace(command, cfg=cfg)
    validate(command.cfg)
    _check_host_options(command)
    from rerl_jax.train import resolve_method  # noqa: PLC0415

    resolve_method(command.cfg)  # unknown method / proposer / learner, or a wrong pair
    envs.make(command.cfg.env, **command.cfg.env_overrides())  # bad overrides fail here
    return dataclasses.replace(command, argv=argv)


def _parse_resume(args: list[str], path: str, argv: tuple[str, ...]) -> TrainCommand:
    from rerl_jax.rundir import RunDir  # noqa: PLC0415

    run = RunDir.open(path)
    saved = run.config()
    host = run.extra.get("command", {})
    default = TrainCommand(
        cfg=saved, resume=path,
        checkpoint_every=host.get("checkpoint_every", TrainCommand.checkpoint_every),
        keep_checkpoints=host.get("keep_checkpoints", TrainCommand.keep_checkpoints),
        plots=host.get("plots", TrainCommand.plots))
    command = tyro.cli(TrainCommand, default=default, args=args, prog="rerl-jax train")
    if command.run_dir is not None and Path(command.run_dir) != Path(path):
        raise ConfigError("give --resume RUN_DIR or --run-dir NEW_DIR, not both")
    conflicts = config_conflicts(saved, command.cfg)
    if conflicts:
        raise ConfigError(f"--resume {path}: flags conflict with its config.json "
                          f"({'; '.join(conflicts)}); a resumed run keeps its config: drop "
                          "those flags, or start a new run")
    _check_host_options(command)
    return dataclasses.replace(command, argv=argv)


def run_train(command: TrainCommand) -> int:
    """The host loop over compiled chunks: log, evaluate, snapshot, checkpoint, stop cleanly.

    Returns the exit code (0); a stop before the end raises RunStopped."""
    import jax  # noqa: PLC0415

    from rerl_jax.checkpoint import Checkpointer, first_nonfinite  # noqa: PLC0415
    from rerl_jax.host import Runs, Schedule, run_chunks  # noqa: PLC0415
    from rerl_jax.progress import Progress  # noqa: PLC0415
    from rerl_jax.rundir import CHECKPOINT_DIR, RunDir, default_run_dir  # noqa: PLC0415
    from rerl_jax.train import make_train  # noqa: PLC0415

    cfg = command.cfg
    trainer = make_train(cfg)  # before any directory exists: a bad config leaves nothing
    chunks = trainer.num_iterations // cfg.iterations_per_chunk
    steps_per_chunk = trainer.steps_per_iteration * cfg.iterations_per_chunk
    key = jax.random.PRNGKey(cfg.seed)
    init_key, eval_key = jax.random.split(key)
    hp = cfg.hp

    if command.resume:
        run = RunDir.open(command.resume)
        if not (run.path / CHECKPOINT_DIR).is_dir():
            raise ConfigError(f"cannot resume {run.path}: it has no {CHECKPOINT_DIR}/ "
                              "(no checkpoint to continue from)")
        ckpt = Checkpointer(run.path / CHECKPOINT_DIR, keep=command.keep_checkpoints)
        try:
            runner, host = ckpt.restore(jax.eval_shape(trainer.init_fn, init_key, hp))
        except BaseException:
            ckpt.close()
            raise
        start_chunk, wall_before = int(host["chunk"]), float(host["wall_clock"])
        run.truncate(start_chunk)  # rows after the checkpoint are redone
    else:
        run = RunDir.create(command.run_dir or default_run_dir(cfg), cfg,
                            argv=list(command.argv), extra={"command": {
                                "checkpoint_every": command.checkpoint_every,
                                "keep_checkpoints": command.keep_checkpoints,
                                "plots": command.plots}})
        try:  # a checkpoint before the first chunk: every run directory is resumable
            ckpt = Checkpointer(run.path / CHECKPOINT_DIR, keep=command.keep_checkpoints)
            runner = trainer.init(init_key, hp)
            ckpt.save(0, runner, {"chunk": 0, "env_steps": 0, "wall_clock": 0.0})
        except BaseException as err:
            run.remove()  # no half-made run left behind
            if isinstance(err, OSError):
                raise ConfigError(f"cannot write checkpoints in {run.path}: "
                                  f"{err.strerror or err}") from None
            raise
        start_chunk, wall_before = 0, 0.0

    progress = Progress(chunks, steps_per_chunk, start_chunk=start_chunk, quiet=command.quiet)
    device = jax.devices()[0]
    progress.say(f"device: {device.platform} ({device.device_kind}); env {cfg.env}, method "
                 f"{cfg.method}, learner {trainer.learner_name}; run directory {run.path}")
    if device.platform == "cpu" and cfg.num_envs == cfg.cpu_num_envs and not command.resume:
        progress.say(f"no accelerator found: training with a smaller batch of {cfg.num_envs} "
                     "envs (--num-envs to change)")
    progress.say(f"{trainer.num_iterations} iterations of {trainer.steps_per_iteration} env "
                 f"steps (B={cfg.num_envs}, T={trainer.env.episode_length}), "
                 f"{trainer.updates_per_iteration} gradient steps each; {chunks} chunks"
                 + (f"; resuming after chunk {start_chunk}" if command.resume else ""))
    progress.say(f"updates every {trainer.update_period} env steps per env "
                 f"({trainer.update_period * cfg.num_envs} env steps between update phases), "
                 f"{trainer.samples_per_env_step:.2f} samples replayed per env step")

    saved_row: dict = run.rows()[-1] if start_chunk and run.rows() else {}

    def train_chunk(state):
        state, metrics = trainer.train_chunk(state, hp)
        metrics, proposal = jax.device_get((metrics, getattr(state, "proposal", None)))
        return state, _with_run_axis(metrics), _with_run_axis(proposal)

    def evaluate(state, chunk):
        return _with_run_axis(jax.device_get(
            trainer.evaluate(state, jax.random.fold_in(eval_key, chunk))))

    def parameter_check(state):
        learner = getattr(state, "learner", None)
        name = first_nonfinite(state if learner is None else learner,
                               "runner." if learner is None else "learner.")
        return lambda r: name

    runs = Runs(names=[run.path.name], train_chunk=train_chunk, evaluate=evaluate,
                parameter_check=parameter_check, run_state=lambda state, r: state,
                run_dirs=[run], checkpoints={0: ckpt})
    schedule = Schedule(chunks, cfg.iterations_per_chunk, steps_per_chunk, cfg.eval_every_chunks,
                        command.checkpoint_every, start_chunk, wall_before)
    try:
        result = run_chunks(
            runs, runner, schedule, stop_on_divergence=True, say=progress.say,
            report=lambda chunk, rows, seconds: progress.chunk_done(chunk, rows[0], seconds),
            resume_hint=f"rerl-jax train --resume {run.path}")
    finally:
        progress.close()
        run.close()
        ckpt.close()
    if command.plots:
        from rerl_jax.inspect_run import draw_run_plots  # noqa: PLC0415

        for problem in draw_run_plots(run.path, trainer.env)[1]:
            progress.say(f"plots: {problem}")
    row = result.rows[0][-1] if result.rows[0] else saved_row
    wall = row.get("wall_clock", 0)
    gradient_steps = row.get("iteration", 0) * trainer.updates_per_iteration
    print(f"done: {cfg.env}/{cfg.method} {row.get('env_steps', 0):,} env steps in "
          f"{wall:.0f}s ({gradient_steps / max(wall, 1e-9):,.0f} gradient steps/s), eval success "
          f"{row.get('eval_success', float('nan')):.3f}; run directory {run.path}", flush=True)
    return 0


def _with_run_axis(tree):
    """A single run's host pytree as a sweep of one: a leading run axis of 1."""
    import jax  # noqa: PLC0415

    return None if tree is None else jax.tree.map(lambda x: np.asarray(x)[None], tree)


# --- commands --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Command:
    """A registered subcommand: `module.parse(args) -> command`, `module.run(command) ->
    exit code | None`. The module is imported only when its command runs."""

    summary: str
    module: str
    parse: str = "parse"
    run: str = "run"

    def load(self):
        import importlib  # noqa: PLC0415

        module = importlib.import_module(self.module)
        return getattr(module, self.parse), getattr(module, self.run)


COMMANDS: dict[str, Command] = {}


def register(name: str, summary: str, module: str, parse: str = "parse",
             run: str = "run") -> None:
    """Add a subcommand, e.g. `register("sweep", "...", "rerl_jax.sweep")`."""
    COMMANDS[name] = Command(summary, module, parse, run)


register("train", "train one run (or --resume one)", __name__, "parse_train", "run_train")
register("eval", "success rate and heat-map of a run's latest checkpoint",
         "rerl_jax.inspect_run", "parse_eval", "run_eval")
register("play", "roll a run's policy out and draw its trajectories (and a video)",
         "rerl_jax.inspect_run", "parse_play", "run_play")
register("plot", "redraw a run's plots, or compare several runs' learning curves",
         "rerl_jax.inspect_run", "parse_plot", "run_plot")
register("sweep", "train a grid of hyperparameters x seeds as one compiled program",
         "rerl_jax.sweep")


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done, 2 bad input, 3 training diverged (NaN / inf), 130 Ctrl-C,
    143 SIGTERM (both after writing a checkpoint)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: rerl-jax COMMAND [options]   (rerl-jax COMMAND --help)")
        for name, command in COMMANDS.items():
            print(f"  {name:<6} {command.summary}")
        return 0 if argv else 2
    name, args = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}; known: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    parse, run = COMMANDS[name].load()
    try:
        try:
            command = parse(args)
        except ValueError as err:  # envs.make and friends name what is allowed
            raise ConfigError(str(err)) from None
        return int(run(command) or 0)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except RunStopped as err:
        print(f"error: {err}" if err.error else str(err), file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
