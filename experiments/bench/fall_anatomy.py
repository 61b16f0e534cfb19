"""Fall anatomy (issues 12 and 14): how and when a trained ant policy falls, on the CPU.

On the free ant the learners level at ≈ 0.8 eval success with nearly every failure a fall
(success + falls ≈ 0.93–1.00, sessions 30–36). This script takes a policy trained on the GPU
(learning_speed.py --save-learner; gpu_learning.sh SAVE_LEARNER=1 brings it back in
results.tgz), rolls it out from the eval's starts on the eval goals, as the eval does, and
asks what the falls have in common:

  policy         the deterministic policy (the eval's) and the exploring one (training's
                 actions): does the eval fall where training would not?
  when           the first fallen step k / T: quartiles over the episodes that fell
  before a fall  over the W steps before s_k, against the same steps of the episodes that did
                 not fall (the matched reference): torso speed ‖v_xy‖, roll/pitch rate
                 ‖ω_xy‖, yaw rate |ω_z|, the torso's highest z, ‖a‖² and the saturated share
                 of action entries (|a| ≥ 0.95)
  recurrence     per goal, the share of its episodes that fell, and how many goals hold the
                 falls: concentrated on a few (a direction the gait cannot take) or spread
                 as independent draws at the mean rate would be (a gait that falls at random)

The observation layout is the ants' (envs/free_ant.py): qpos (15) = torso x, y, z,
quaternion (w, x, y, z), 8 joints; qvel (14) = torso linear velocity (world), angular velocity
(body), 8 joint velocities. Point envs never fall: the script says so and exits 0.

    python experiments/bench/fall_anatomy.py \\
        --learner runs/x/free_ant-rerl_ppo-ref/ref.learner.npz --episodes-per-goal 4

Bad input: one line on stderr, exit code 2.
"""

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [ROOT, HERE]

SATURATED = 0.95  # as rerl_jax.evaluate.SATURATED
ANT_ENVS = ("free_ant", "ant_maze")
# Indices into the ants' observation (29,).
TORSO_Z, QUAT, LIN_VEL, ANG_VEL = 2, slice(3, 7), slice(15, 18), slice(18, 21)


class InputError(Exception):
    """Bad command-line input: a one-line message, exit code 2."""


# --------------------------------------------------------------------------------------------
# The analysis: numpy on whole episodes


def first_falls(done):
    """done (B, T+1) latched -> (fell (B,) bool, k (B,) the first fallen index, T+1 where
    none fell)."""
    import numpy as np

    fell = done[:, -1] > 0
    k = np.where(fell, np.argmax(done > 0, axis=1), done.shape[1])
    return fell, k


def step_features(obs, actions):
    """The per-step signals the anatomy compares. obs (B, T+1, 29) s_0..s_T, actions (B, T, A)
    -> {name: (B, T)} for steps t = 0..T−1 (the state s_t and the action a_t taken in it)."""
    import numpy as np

    s = obs[:, :-1]
    quat = s[..., QUAT]
    up_z = 1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)
    return {"speed": np.linalg.norm(s[..., LIN_VEL][..., :2], axis=-1),
            "tilt_rate": np.linalg.norm(s[..., ANG_VEL][..., :2], axis=-1),
            "yaw_rate": np.abs(s[..., ANG_VEL][..., 2]),
            "height": s[..., TORSO_Z],
            "up_z": up_z,
            "action_sq": np.sum(actions ** 2, axis=-1),
            "saturated": np.mean(np.abs(actions) >= SATURATED, axis=-1)}


def before_fall(features, fell, k, window):
    """Each feature's mean over the `window` steps before each fall (t = k−W..k−1, clipped at
    0), and over the same steps of the episodes that did not fall (their t = k−W..k−1 for every
    fall's k: the reference at the same time into the episode). features {name: (B, T)};
    fell, k (B,) -> {name: {"fell": mean, "upright": mean}}; NaN where a side is empty.
    `height` is the mean of each window's maximum (a hop before the fall)."""
    import numpy as np

    steps = next(iter(features.values())).shape[1]
    upright = np.flatnonzero(~fell)
    out = {}
    for name, values in features.items():
        reduce = np.max if name == "height" else np.mean
        fallen_side, upright_side = [], []
        for b in np.flatnonzero(fell):
            lo, hi = max(int(k[b]) - window, 0), min(int(k[b]), steps)
            if hi <= lo:
                continue
            fallen_side.append(reduce(values[b, lo:hi]))
            if upright.size:
                upright_side.append(np.mean(reduce(values[upright, lo:hi], axis=1)))
        out[name] = {"fell": float(np.mean(fallen_side)) if fallen_side else math.nan,
                     "upright": float(np.mean(upright_side)) if upright_side else math.nan}
    return out


def recurrence(fell_by_goal):
    """fell_by_goal (K, E) bool: each goal's E episodes -> {"rate", "goals_with_falls",
    "goals_with_falls_if_random", "top_share"}: the mean fall rate p; how many goals had a
    fall; how many would, were each episode an independent draw at p (K·(1 − (1−p)^E)); and the
    share of all falls on the tenth of the goals with the most (0.1 if spread evenly)."""
    import numpy as np

    num_goals, per_goal = fell_by_goal.shape
    rate = float(fell_by_goal.mean())
    counts = np.sort(fell_by_goal.sum(axis=1))[::-1]
    top = max(1, num_goals // 10)
    return {"rate": rate, "goals_with_falls": int(np.sum(counts > 0)),
            "goals_with_falls_if_random": float(num_goals * (1 - (1 - rate) ** per_goal)),
            "top_share": float(counts[:top].sum() / counts.sum()) if counts.sum() else math.nan}


def anatomy(obs, actions, done, success, num_goals, window):
    """Everything the report prints, for B = K·E episodes (goal-major: episodes k·E..k·E+E−1
    are goal k's). obs (B, T+1, O), actions (B, T, A), done (B, T+1), success (B,)."""
    import numpy as np

    fell, k = first_falls(done)
    steps = actions.shape[1]
    quartiles = (np.percentile(k[fell] / steps, [25, 50, 75]).tolist() if fell.any()
                 else [math.nan] * 3)
    return {"episodes": int(len(fell)), "success": float(np.mean(success)),
            "fell": float(np.mean(fell)),
            "fell_before_success": float(np.mean(fell & ~success.astype(bool))),
            "fall_time_quartiles": quartiles,
            "before_fall": before_fall(step_features(obs, actions), fell, k, window),
            "recurrence": recurrence(fell.reshape(num_goals, -1))}


# --------------------------------------------------------------------------------------------
# Rolling the saved policy out


def load_policy(path: Path, seed_index: int, env_kwargs: list[str]):
    """(trainer, runner with the saved learner of seed `seed_index`, meta). The run's config,
    at a small region memory (the learner does not depend on it) and any --env-kwargs added."""
    import jax
    import numpy as np
    from learning_speed import _learner_entries

    from rerl_jax import train
    from rerl_jax.config import ConfigError, config_from_dict

    try:
        with np.load(path) as data:
            saved = {key: data[key] for key in data.files}
        meta = json.loads(saved.pop("__meta__").tobytes().decode())
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"--learner {path} is not a learning_speed.py --save-learner file "
                         f"({type(err).__name__})") from None
    if not 0 <= seed_index < len(meta["seeds"]):
        raise InputError(f"--seed-index must be in [0, {len(meta['seeds'])}), got {seed_index}")
    cfg = config_from_dict(meta["config"])
    cfg = dataclasses.replace(cfg, num_envs=min(cfg.num_envs, 16), region_capacity=16,
                              env_kwargs=(*cfg.env_kwargs, *env_kwargs))
    try:
        trainer = train.make_train(cfg)
    except (ConfigError, ValueError) as err:
        raise InputError(f"{path}: its config does not build here: {err}") from None
    runner = trainer.init(jax.random.PRNGKey(meta["seeds"][seed_index]), cfg.hp)
    keep = dict(_learner_entries(runner))
    flat, treedef = jax.tree_util.tree_flatten_with_path(runner.learner)
    leaves = []
    for key_path, leaf in flat:
        key = jax.tree_util.keystr(key_path)
        if key in keep:
            if key not in saved or saved[key].shape[1:] != np.shape(leaf):
                raise InputError(f"{path}: leaf {key} is missing or of another shape "
                                 "(another learner or code version?)")
            leaf = jax.numpy.asarray(saved[key][seed_index], dtype=leaf.dtype)
        leaves.append(leaf)
    return trainer, runner.replace(learner=jax.tree_util.tree_unflatten(treedef, leaves)), meta


def roll_out(trainer, runner, episodes_per_goal: int, deterministic: bool, key):
    """The eval's rollout (rerl_jax.evaluate.make_evaluate) keeping the trajectories: the
    eval goals, each the target of E episodes, conditioned on g = g* and the method's ḡ."""
    import jax.numpy as jnp
    import numpy as np

    from rerl_jax.inspect_run import rollout

    goals = jnp.asarray(trainer.env.eval_goals())
    targets = jnp.repeat(goals, episodes_per_goal, axis=0)
    ep = rollout(trainer, runner, targets, key, deterministic)
    t = ep.trajectory
    obs, actions, done, success = (np.asarray(x) for x in (t.obs, t.actions, t.done, ep.success))
    return obs, actions, done, success, int(goals.shape[0])


# --------------------------------------------------------------------------------------------
# Report


FEATURE_WORDS = {"speed": "torso speed ‖v_xy‖", "tilt_rate": "roll/pitch rate ‖ω_xy‖",
                 "yaw_rate": "yaw rate |ω_z|", "height": "highest torso z",
                 "up_z": "up axis z", "action_sq": "‖a‖²", "saturated": "saturated share"}


def report(name: str, result: dict, window: int) -> str:
    """The lines printed for one policy mode."""
    q = result["fall_time_quartiles"]
    r = result["recurrence"]
    lines = [f"{name}: {result['episodes']} episodes, success {result['success']:.3f}, fell "
             f"{result['fell']:.3f} (before g* {result['fell_before_success']:.3f}); fall time "
             f"k/T quartiles {q[0]:.2f} {q[1]:.2f} {q[2]:.2f}",
             f"  falls by goal: {r['goals_with_falls']} goals had one (independent draws at the "
             f"mean rate: {r['goals_with_falls_if_random']:.1f}); the tenth of the goals with "
             f"the most hold {r['top_share']:.2f} of the falls (even spread: 0.10)",
             f"  the {window} steps before a fall, against the same steps of the episodes that "
             "stayed up:"]
    for feature, words in FEATURE_WORDS.items():
        side = result["before_fall"][feature]
        lines.append(f"    {words:<24} fell {side['fell']:8.3f}   upright {side['upright']:8.3f}")
    return "\n".join(lines)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--learner", required=True, type=Path,
                        help="a learning_speed.py --save-learner file (<variant>.learner.npz)")
    parser.add_argument("--seed-index", type=int, default=0,
                        help="which of the file's seeds (0-based)")
    parser.add_argument("--episodes-per-goal", type=int, default=4)
    parser.add_argument("--window", type=int, default=10,
                        help="steps before a fall that are compared (default 10 = 0.5 s)")
    parser.add_argument("--policy", default="deterministic,exploring",
                        help="comma list of deterministic (the eval's) and exploring")
    parser.add_argument("--env-kwargs", action="append", default=[], metavar="KEY=VALUE",
                        help="env constructor overrides on top of the run's (repeatable), "
                             "e.g. reset_noise=0")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    args = parser.parse_args(argv)
    if not args.learner.is_file():
        raise InputError(f"--learner {args.learner}: no such file")
    if args.episodes_per_goal < 1 or args.window < 1:
        raise InputError("--episodes-per-goal and --window must be >= 1")
    modes = [m for m in args.policy.split(",") if m]
    bad = [m for m in modes if m not in ("deterministic", "exploring")]
    if bad or not modes:
        raise InputError(f"--policy takes deterministic and/or exploring, got {args.policy!r}")
    args.modes = modes
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(list(sys.argv[1:] if argv is None else argv))
        trainer, runner, meta = load_policy(args.learner, args.seed_index, args.env_kwargs)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import jax

    env = trainer.env
    print(f"{meta['name']}: {trainer.cfg.env}/{trainer.cfg.method}, seed "
          f"{meta['seeds'][args.seed_index]}, after {meta['env_steps']:,} env steps; "
          f"{args.episodes_per_goal} episodes per eval goal, T = {env.episode_length}")
    if trainer.cfg.env not in ANT_ENVS:
        print(f"{trainer.cfg.env} never falls (no health check): nothing to dissect")
        return 0
    results = {}
    for index, mode in enumerate(args.modes):
        key = jax.random.fold_in(jax.random.PRNGKey(meta["seeds"][args.seed_index]), index)
        obs, actions, done, success, num_goals = roll_out(
            trainer, runner, args.episodes_per_goal, mode == "deterministic", key)
        results[mode] = anatomy(obs, actions, done, success, num_goals, args.window)
        print(report(mode, results[mode], args.window))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"meta": {k: meta[k] for k in ("name", "seeds",
                                                                       "env_steps")},
                                        "seed_index": args.seed_index,
                                        "env_kwargs": args.env_kwargs, "results": results},
                                       indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
