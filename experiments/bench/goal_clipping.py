"""How many eval goals the off-policy learners' goal normaliser clips, over training (issue 12).

DDPG and TD3 standardise the goal input with running statistics and clip it to ±norm_clip σ
(HER baselines' clip_range 5). Where the statistics come from is `goal_stats_from`:
`achieved` folds the rollouts' φ(s_t); `trained` folds the goals of every minibatch (desired
and HER-relabelled, as HER baselines' `store_episode` does through its HER sampler). While the
ant has not left the start, achieved goals spread little, so far eval goals sit past 5 σ in a
coordinate and several of them reach the networks as one input. This trains --env with
--method for --chunks chunks of --iterations iterations at --num-envs envs under each setting
of --stats, and prints after each chunk: the goal statistics' mean and std, the share of the
env's eval goals clipped in at least one coordinate, how many distinct inputs the eval goals
become, and the chunk's mean final distance:

    python experiments/bench/goal_clipping.py --env ant_maze --method her --chunks 6

CPU-sized defaults (B = 64, minibatch 256). Bad input: one line on stderr, exit code 2.
"""

import argparse
import dataclasses
import sys
import time

STATS = ("achieved", "trained")


class InputError(ValueError):
    pass


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ant_maze")
    parser.add_argument("--method", default="her", help="an off-policy method (her, rerl, hgg)")
    parser.add_argument("--stats", default="achieved,trained", help="comma list of "
                        f"goal_stats_from settings ({', '.join(STATS)})")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--chunks", type=int, default=6)
    parser.add_argument("--iterations", type=int, default=2, help="iterations per chunk")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.stats = [s.strip() for s in args.stats.split(",") if s.strip()]
    if not args.stats or not set(args.stats) <= set(STATS):
        raise InputError(f"--stats must be a comma list of {', '.join(STATS)}, got "
                         f"{','.join(args.stats)!r}")
    for name in ("num_envs", "batch_size", "chunks", "iterations"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def make_config(args, stats):
    import envs  # noqa: PLC0415
    from rerl_jax import methods  # noqa: PLC0415
    from rerl_jax.cli import env_defaults  # noqa: PLC0415
    from rerl_jax.config import ConfigError, validate  # noqa: PLC0415

    try:
        cfg = dataclasses.replace(env_defaults(args.env, args.method), method=args.method)
        learner = cfg.learner or methods.preset(args.method).learner
        horizon = envs.make(cfg.env, **cfg.env_overrides()).episode_length
    except (ConfigError, ValueError) as err:
        raise InputError(str(err).strip("'\"")) from None
    if learner not in ("ddpg", "td3"):
        raise InputError(f"--method must use an off-policy learner (ddpg, td3); {args.method} "
                         f"uses {learner}")
    learner_cfg = dataclasses.replace(getattr(cfg, learner), goal_stats_from=stats)
    steps = args.num_envs * horizon * args.iterations * args.chunks
    cfg = dataclasses.replace(cfg, num_envs=args.num_envs, batch_size=args.batch_size,
                              iterations_per_chunk=args.iterations, total_env_steps=steps,
                              **{learner: learner_cfg})
    try:
        validate(cfg)
    except ConfigError as err:
        raise InputError(str(err)) from None
    return cfg, learner


def clipped_share(eval_goals, mean, std, norm_clip):
    """(share of eval goals (M, G) past ±norm_clip σ in a coordinate, distinct clipped inputs)."""
    import numpy as np  # noqa: PLC0415

    z = (eval_goals - mean) / std
    clipped = float(np.any(np.abs(z) > norm_clip, axis=1).mean())
    inputs = np.round(np.clip(z, -norm_clip, norm_clip), 4)
    return clipped, len({tuple(row) for row in inputs})


def run(args, stats, say=print):
    import jax  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415

    from rerl_jax.train import make_train  # noqa: PLC0415

    cfg, learner = make_config(args, stats)
    learner_cfg = getattr(cfg, learner)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(args.seed), cfg.hp)
    eval_goals = np.asarray(trainer.env.eval_goals())
    rows = []
    start = time.time()
    for chunk in range(args.chunks):
        runner, metrics = trainer.train_chunk(runner, cfg.hp)
        stats_now = runner.learner.goal_stats
        mean = np.asarray(stats_now.mean)
        std = np.sqrt(np.maximum(np.asarray(stats_now.var), learner_cfg.norm_eps ** 2))
        clipped, distinct = clipped_share(eval_goals, mean, std, learner_cfg.norm_clip)
        steps = (chunk + 1) * args.iterations * args.num_envs * trainer.env.episode_length
        row = (stats, steps, mean, std, clipped, distinct,
               float(np.mean(np.asarray(metrics["final_distance"]))))
        rows.append(row)
        say(f"[{stats}] {steps:>9,} env steps ({time.time() - start:5.0f} s) | goal mean "
            f"{np.array2string(mean, precision=2)} std {np.array2string(std, precision=2)} | "
            f"eval goals clipped {clipped:.2f}, distinct {distinct}/{len(eval_goals)} | "
            f"final distance {row[-1]:.2f}")
    return rows


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        results = [row for stats in args.stats for row in run(args, stats)]
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"\n{args.env} {args.method}, B = {args.num_envs}, seed {args.seed}")
    print("| goal stats | env steps | goal std | eval goals clipped | distinct inputs | "
          "final distance |")
    print("|---|---|---|---|---|---|")
    for stats, steps, _, std, clipped, distinct, distance in results:
        print(f"| {stats} | {steps:,} | {', '.join(f'{s:.2f}' for s in std)} | {clipped:.2f} | "
              f"{distinct} | {distance:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
