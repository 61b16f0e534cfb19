"""`rerl-jax eval | play | plot`: look at a run from its directory and latest checkpoint.

    rerl-jax eval RUN_DIR [--episodes-per-goal E] [--seed S]
        success rate on the env's eval goals, plots/eval_heatmap.png, eval.json
    rerl-jax play RUN_DIR [--goal X,Y ...] [--out PNG] [--no-video]
        deterministic rollouts toward the goals (default: up to 16 eval goals) drawn over the
        maze (plots/play.png) and, where MuJoCo can render, an animated GIF (plots/play.gif)
    rerl-jax plot RUN_DIR [RUN_DIR ...] [--out PNG] [--x env_steps|wall_clock] [--y NAME]
        one run: redraw its plots/; several: their curves on one figure, runs that share a
        config apart from the seed as mean ± std

Every command only reads the run (and writes plots / eval.json into it); bad input is a
ConfigError (one line, exit 2).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Annotated

import tyro

from rerl_jax.config import ConfigError, TrainConfig
from rerl_jax.rundir import CHECKPOINT_DIR, PLOT_DIR, RunDir, config_to_dict, flatten_dict

# --- shared ------------------------------------------------------------------------------------


def draw_run_plots(path, env=None) -> tuple[list[Path], list[str]]:
    """Draw plots/learning_curve.png, goals.png and success_heatmap.png of a run from its
    metrics and snapshots. Returns (written paths, one-line problems); never raises for a
    plot that cannot be drawn (a run that stopped early may lack snapshots)."""
    from rerl_jax import plots  # noqa: PLC0415

    run = RunDir.open(path)
    cfg = run.config()
    if env is None:
        env = _make_env(cfg)
    name = f"{cfg.env}/{cfg.method}, seed {cfg.seed}"
    out_dir = run.subdir(PLOT_DIR)
    written, problems = [], []
    rows = run.rows()
    snapshots = run.snapshots()
    jobs = [
        ("learning_curve.png", lambda p: plots.plot_learning_curve(
            rows, p, title=f"learning curve: {name}")),
        ("goals.png", lambda p: plots.plot_goals(
            env, snapshots, p, title=f"proposed goals (●) and anti-goals (×) by region: {name}")),
    ]
    evals = [(c, s) for c, s in snapshots if "eval_success_per_goal" in s]
    if evals:
        chunk, last = evals[-1]
        jobs.append(("success_heatmap.png", lambda p: plots.plot_heatmap(
            env, last["eval_goals"], last["eval_success_per_goal"], p,
            title=f"eval success per cell after {int(last['env_steps']):,} env steps: {name}")))
    else:
        problems.append("no evaluation snapshot yet: no success_heatmap.png")
    if not rows:
        problems.append("no metric rows yet")
    for file, draw in jobs:
        try:
            written.append(draw(out_dir / file))
        except Exception as err:  # noqa: BLE001  (a plot must never cost the run)
            problems.append(f"could not draw {file}: {err}")
    return written, problems


def _make_env(cfg: TrainConfig):
    from rerl_jax.train import make_env  # noqa: PLC0415

    return make_env(cfg)


def load_latest(run: RunDir, cfg: TrainConfig | None = None):
    """(trainer, runner, host) of the run's latest checkpoint; ConfigError if there is none
    or it is unreadable."""
    import jax  # noqa: PLC0415

    from rerl_jax.checkpoint import Checkpointer  # noqa: PLC0415
    from rerl_jax.train import make_train  # noqa: PLC0415

    cfg = cfg or run.config()
    trainer = make_train(cfg)
    init_key = jax.random.split(jax.random.PRNGKey(cfg.seed))[0]
    ckpt = Checkpointer(run.path / CHECKPOINT_DIR, read_only=True)
    try:
        if ckpt.latest_step() is None:
            raise ConfigError(f"no complete checkpoint in {run.path / CHECKPOINT_DIR}")
        runner, host = ckpt.restore(jax.eval_shape(trainer.init_fn, init_key, cfg.hp))
    finally:
        ckpt.close()
    return trainer, runner, host


def _trained_for(host: dict) -> str:
    return f"checkpoint of chunk {host['chunk']} ({host['env_steps']:,} env steps)"


# --- eval --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EvalCommand:
    """Evaluate a run's latest checkpoint on the env's eval goals; draw the heat-map."""

    run_dir: tyro.conf.Positional[str]
    """The run directory."""
    episodes_per_goal: int = 0
    """Episodes per eval goal; 0 = the run's own eval_episodes_per_goal."""
    seed: int = 0
    """Seed of the evaluation episodes (start noise)."""


def parse_eval(args: list[str]) -> EvalCommand:
    command = tyro.cli(EvalCommand, args=args, prog="rerl-jax eval")
    if command.episodes_per_goal < 0:
        raise ConfigError(f"episodes-per-goal must be >= 0, got {command.episodes_per_goal}")
    RunDir.open(command.run_dir)
    return command


def run_eval(command: EvalCommand) -> int:
    import jax  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    from rerl_jax import plots  # noqa: PLC0415

    run = RunDir.open(command.run_dir)
    cfg = run.config()
    if command.episodes_per_goal:  # static in the evaluator, not in the checkpointed state
        cfg = dataclasses.replace(cfg, eval_episodes_per_goal=command.episodes_per_goal)
    trainer, runner, host = load_latest(run, cfg)
    result = jax.device_get(trainer.evaluate(runner, jax.random.PRNGKey(command.seed)))
    goals, per_goal = np.asarray(result.goals), np.asarray(result.success_per_goal)
    heatmap = plots.plot_heatmap(
        trainer.env, goals, per_goal, run.subdir(PLOT_DIR) / "eval_heatmap.png",
        title=f"eval success per cell ({_trained_for(host)}): mean {per_goal.mean():.2f}")
    report = {"checkpoint_chunk": host["chunk"], "env_steps": host["env_steps"],
              "success_rate": float(result.success_rate),
              "final_distance": float(result.final_distance),
              "episodes_per_goal": cfg.eval_episodes_per_goal, "seed": command.seed,
              "goals": goals.tolist(), "success_per_goal": per_goal.tolist(),
              "evaluated": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    (run.path / "eval.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"eval: {run.path} {_trained_for(host)}: success {float(result.success_rate):.3f} "
          f"over {len(goals)} goals x {cfg.eval_episodes_per_goal} episodes, final distance "
          f"{float(result.final_distance):.3f}; heat-map {heatmap}", flush=True)
    return 0


# --- play --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PlayCommand:
    """Roll a run's policy out from its latest checkpoint and draw the trajectories."""

    run_dir: tyro.conf.Positional[str]
    """The run directory."""
    goal: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """A target X,Y[,Z...] (as many coordinates as the goal space); repeat --goal for more, or
    separate them by ';'. Negative numbers: --goal=-3,2. Default: eval goals."""
    max_goals: int = 16
    """Without --goal: this many eval goals, evenly spread over the env's list."""
    out: str | None = None
    """PNG to write (default RUN_DIR/plots/play.png; the video next to it, .gif)."""
    video: bool = True
    """Also render an animated GIF with MuJoCo's renderer where the machine can render."""
    seed: int = 0
    """Seed of the episodes' start noise."""


def parse_play(args: list[str]) -> PlayCommand:
    # MuJoCo picks its GL backend when first imported; headless machines need egl (or osmesa).
    os.environ.setdefault("MUJOCO_GL", "egl")
    command = tyro.cli(PlayCommand, args=args, prog="rerl-jax play")
    if command.max_goals < 1:
        raise ConfigError(f"max-goals must be >= 1, got {command.max_goals}")
    run = RunDir.open(command.run_dir)
    parse_goals(command.goal, _make_env(run.config()).goal_size)  # fail before any work
    return command


def parse_goals(items, goal_size: int):
    """'X,Y' strings (or 'X,Y;X,Y') -> (K, G) array; ConfigError naming the bad item."""
    import numpy as np  # noqa: PLC0415

    goals = []
    for item in items:
        for text in item.replace(";", " ").split():
            try:
                goal = [float(v) for v in text.split(",")]
            except ValueError:
                raise ConfigError(f"--goal {text!r} is not numbers X,Y[,...]") from None
            if len(goal) != goal_size or not all(math.isfinite(v) for v in goal):
                raise ConfigError(f"--goal {text!r} must have {goal_size} finite coordinates "
                                  f"(the env's goal space is {goal_size}-dimensional)")
            goals.append(goal)
    return np.asarray(goals, np.float32).reshape(-1, goal_size)


def rollout(trainer, runner, targets, key, deterministic: bool = True):
    """Episodes toward `targets` (K, G), conditioned as in evaluation; the deterministic policy
    (the eval's) or, with deterministic=False, training's exploring one."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    from rerl_jax.rollout import reset_envs, run_episode, set_targets  # noqa: PLC0415

    env = trainer.env
    targets = jnp.asarray(targets)

    @jax.jit
    def run(key):
        reset_key, policy_key = jax.random.split(key)
        state = set_targets(reset_envs(env, reset_key, targets.shape[0]), targets)
        anti = state.info["start"]
        if trainer.method.eval_anti_goal == "zero":
            anti = jnp.zeros_like(anti)
        policy = trainer.policy(runner, trainer.cfg.hp, deterministic)
        return run_episode(env, state, targets, anti, policy, policy_key)

    return jax.device_get(run(key))


def run_play(command: PlayCommand) -> int:
    import jax  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    from rerl_jax import plots  # noqa: PLC0415

    run = RunDir.open(command.run_dir)
    trainer, runner, host = load_latest(run)
    env = trainer.env
    targets = parse_goals(command.goal, env.goal_size)
    if not len(targets):
        goals = np.asarray(env.eval_goals())
        picks = np.unique(np.linspace(0, len(goals) - 1, min(command.max_goals, len(goals)))
                          .round().astype(int))
        targets = goals[picks]
    episode = rollout(trainer, runner, targets, jax.random.PRNGKey(command.seed))
    out = Path(command.out) if command.out else run.subdir(PLOT_DIR) / "play.png"
    png = plots.plot_trajectories(
        env, episode.trajectory.achieved, targets, out, success=episode.success,
        title=f"policy rollouts ({_trained_for(host)}): "
              f"{np.mean(episode.success):.0%} reached g*")
    episodes = f"{len(targets)} episode" + ("s" if len(targets) != 1 else "")
    print(f"play: {episodes}, {np.mean(episode.success):.0%} reached the target; "
          f"trajectories {png}", flush=True)
    if command.video:
        gif, why = render_video(env, np.asarray(episode.trajectory.obs),
                                np.asarray(episode.trajectory.achieved), np.asarray(targets),
                                out.with_suffix(".gif"))
        print(f"play: video {gif}" if gif else f"play: no video: {why}", flush=True)
    return 0


def render_video(env, obs, achieved, targets, path, *, episodes: int = 4, size: int = 320,
                 max_frames: int = 240):
    """Animated GIF of the first episodes, rendered by MuJoCo from a top-down camera, with
    markers added to the scene: φ(s_t) (red) and the target g* within δ (green).

    obs (E, T+1, O) begins with qpos (every env here observes [qpos, qvel]); achieved
    (E, T+1, G); targets (E, G). Returns (path, None) or (None, the reason it cannot render)."""
    try:
        import mujoco  # noqa: PLC0415
        from PIL import Image  # noqa: PLC0415

        model = copy.copy(env.sys.mj_model)
        (x0, x1), (y0, y1) = _limits(env)
        # The clip planes scale with the model's extent: a lone point mass has a tiny one.
        model.stat.extent = max(float(model.stat.extent), x1 - x0, y1 - y0)
        renderer = mujoco.Renderer(model, size, size)
    except Exception as err:  # noqa: BLE001  (no GL on this machine, in any of its forms)
        reason = " ".join(str(err).split())[:160] or type(err).__name__
        return None, (f"MuJoCo cannot render on this machine ({reason}); try MUJOCO_GL=egl or "
                      "MUJOCO_GL=osmesa; the trajectory PNG is written all the same")
    try:
        data = mujoco.MjData(model)
        camera = mujoco.MjvCamera()
        camera.lookat[:] = [(x0 + x1) / 2, (y0 + y1) / 2, 0.0]
        camera.distance = 1.2 * max(x1 - x0, y1 - y0)
        camera.elevation, camera.azimuth = -90.0, 90.0
        obs = obs[:episodes]
        stride = max(1, obs.shape[0] * obs.shape[1] // max_frames)
        frames = []
        for e in range(obs.shape[0]):
            for t in range(0, obs.shape[1], stride):
                data.qpos[:] = obs[e, t, :model.nq]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera)
                _marker(renderer.scene, achieved[e, t], 0.25, (0.9, 0.1, 0.1, 1.0))
                _marker(renderer.scene, targets[e], env.goal_threshold, (0.1, 0.8, 0.2, 0.6))
                frames.append(Image.fromarray(renderer.render()))
        renderer.close()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        frames[0].save(path, save_all=True, append_images=frames[1:], duration=50, loop=0)
        return path, None
    except Exception as err:  # noqa: BLE001
        return None, f"rendering failed ({' '.join(str(err).split())[:160]})"


def _marker(scene, position, radius: float, rgba) -> None:
    """Add a sphere at the first two coordinates of `position` to a MuJoCo scene."""
    import mujoco  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    if scene.ngeom >= scene.maxgeom:
        return
    pos = np.zeros(3)
    pos[:2] = np.asarray(position)[:2]
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                        np.full(3, radius), pos, np.eye(3).ravel(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def _limits(env):
    from rerl_jax import plots  # noqa: PLC0415

    return plots.maze_limits(env)


# --- plot --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PlotCommand:
    """Redraw one run's plots, or compare several runs' learning curves on one figure."""

    run_dirs: Annotated[tuple[str, ...], tyro.conf.Positional]
    """One or more run directories."""
    out: str | None = None
    """PNG of the comparison (several runs); default ./compare-<YYYYmmdd-HHMMSS>.png."""
    x: str = "env_steps"
    """x axis of the comparison: env_steps or wall_clock."""
    y: str = "eval_success"
    """Metric on the y axis of the comparison (a column of metrics.csv)."""


def parse_plot(args: list[str]) -> PlotCommand:
    command = tyro.cli(PlotCommand, args=args, prog="rerl-jax plot")
    if not command.run_dirs:
        raise ConfigError("give at least one RUN_DIR")
    if command.x not in ("env_steps", "wall_clock"):
        raise ConfigError(f"--x must be env_steps or wall_clock, got {command.x!r}")
    for path in command.run_dirs:
        RunDir.open(path)
    return command


def group_runs(runs: list[RunDir]) -> dict[str, list[RunDir]]:
    """Runs grouped by config apart from the seed; labels name what differs between groups."""
    configs = [{k: v for k, v in flatten_dict(config_to_dict(r.config())).items() if k != "seed"}
               for r in runs]
    keys = [json.dumps(c, sort_keys=True, default=str) for c in configs]
    firsts = {k: c for k, c in zip(keys, configs, strict=True)}
    varying = sorted({name for c in firsts.values() for name in c
                      if len({json.dumps(o.get(name), default=str) for o in firsts.values()})
                      > 1})
    groups: dict[str, list[RunDir]] = {}
    for config, run in zip(configs, runs, strict=True):
        label = f"{config['env']}/{config['method']}"
        extra = [f"{n}={config.get(n)}" for n in varying if n not in ("env", "method")]
        if extra:
            label += " " + " ".join(extra)
        groups.setdefault(label, []).append(run)
    return groups


def run_plot(command: PlotCommand) -> int:
    from rerl_jax import plots  # noqa: PLC0415

    runs = [RunDir.open(p) for p in command.run_dirs]
    if len(runs) == 1:
        written, problems = draw_run_plots(runs[0].path)
        for problem in problems:
            print(f"plot: {problem}", flush=True)
        for path in written:
            print(f"plot: {path}", flush=True)
        return 0
    groups = group_runs(runs)
    out = Path(command.out or f"compare-{time.strftime('%Y%m%d-%H%M%S')}.png")
    path = plots.plot_curves({label: [r.rows() for r in members]
                              for label, members in groups.items()}, out,
                             x=command.x, y=command.y,
                             title=f"{plots.LABELS.get(command.y, command.y)}: "
                                   f"{len(runs)} runs in {len(groups)} group(s)")
    print(f"plot: {len(runs)} runs in {len(groups)} group(s) -> {path}", flush=True)
    return 0
