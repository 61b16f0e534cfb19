"""GoalGAN's share of an iteration (issue 16: the GAN's training step < 20% of an iteration at
B = 1024): the steady time per iteration of `goalgan` (a GAN round after every iteration, the
default) against the same run whose rounds never end (`goalgan.iterations_per_round` larger than
the timed iterations, so no GAN step runs after the first iteration's pre-training), both after
compile, one process, one device. Share = (t_gan − t_off) / t_gan.

    python experiments/bench/goalgan_cost.py --env point_maze --num-envs 1024     # GPU
    python experiments/bench/goalgan_cost.py --env point_nd --num-envs 32 --iterations 2  # CPU

Prints one table (and JSON with --json PATH).
"""

import argparse
import json
import os
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(os.path.dirname(HERE))]


def time_per_iteration(cfg, repeats: int) -> tuple[float, float]:
    """(seconds per iteration over `repeats` steady chunks, compile + first chunk seconds)."""
    import jax

    from rerl_jax.train import make_train

    trainer = make_train(cfg)
    runner = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0), cfg.hp))
    start = time.perf_counter()
    runner, _ = jax.block_until_ready(trainer.train_chunk(runner, cfg.hp))  # compile + pretrain
    first = time.perf_counter() - start
    start = time.perf_counter()
    for _ in range(repeats):
        runner, _ = jax.block_until_ready(trainer.train_chunk(runner, cfg.hp))
    return (time.perf_counter() - start) / (repeats * cfg.iterations_per_chunk), first


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="point_maze")
    parser.add_argument("--method", default="goalgan", choices=["goalgan", "goalgan_ddpg"])
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--iterations", type=int, default=4, help="iterations per chunk")
    parser.add_argument("--repeats", type=int, default=3, help="timed chunks")
    parser.add_argument("--json", default="")
    args = parser.parse_args(argv)

    import jax

    from rerl_jax.cli import env_defaults
    from rerl_jax.config import config_from_dict

    base = config_from_dict({"method": args.method, "num_envs": args.num_envs,
                             "iterations_per_chunk": args.iterations},
                            env_defaults(args.env, args.method))
    never = (args.repeats + 2) * args.iterations  # rounds longer than the run
    rows = []
    for name, rounds in (("gan every iteration", 1), ("gan off (rounds never end)", never)):
        cfg = config_from_dict({"goalgan": {"iterations_per_round": rounds}}, base)
        seconds, first = time_per_iteration(cfg, args.repeats)
        rows.append({"variant": name, "s_per_iteration": seconds, "first_chunk_s": first})
        print(f"  {name}: {seconds:.4f} s / iteration, compile + first chunk {first:.1f} s",
              flush=True)  # as it goes, so a time limit still leaves the first row
    share = (rows[0]["s_per_iteration"] - rows[1]["s_per_iteration"]) / rows[0]["s_per_iteration"]
    print(f"device: {jax.devices()[0].device_kind}; env {args.env}, {args.method}, "
          f"B = {args.num_envs}, M = {args.num_envs // base.goalgan.attempts_per_goal} goals")
    print(f"{'variant':<30} {'s / iteration':>14} {'compile + first chunk s':>24}")
    for row in rows:
        print(f"{row['variant']:<30} {row['s_per_iteration']:>14.4f} {row['first_chunk_s']:>24.1f}")
    print(f"GAN share of an iteration: {100 * share:.1f} % (target < 20 %)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "env": args.env,
                       "num_envs": args.num_envs, "rows": rows, "gan_share": share}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
