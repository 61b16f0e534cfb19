"""Throughput of the whole compiled training loop (rollout + goals + memory + updates).

For each B: env steps/s (steady chunks, after compile), compile time and peak device memory of
`rerl` and `her` (DDPG) and `rerl_ppo` and `sr` (PPO) on one env, next to
  - the raw env stepping ceiling (random actions in one scan, `env_throughput.measure`),
  - brax's own SAC trainer on the same env, same B and the same gradient steps per env step
    (`grad_updates_per_step = UTD · B`), hidden layers as ours (3 × 256), batch size as ours,
  - brax's own PPO trainer on the same env with the PPO settings of `rerl_ppo`: same B,
    unroll_length, unrolls per update (brax batch_size = B · unrolls / num_minibatches),
    num_minibatches, epochs (num_updates_per_batch) and hidden layers (--ppo-hidden, both nets).
    `sr` updates once per episode (its reward needs the sibling's final state): its update
    batch is the whole episode, T / unroll_length unrolls per env.
Each variant runs in its own process, so peak memory and compile caches are its own.

    python experiments/bench/train_throughput.py                          # GPU defaults
    python experiments/bench/train_throughput.py --env point_nd --batch-sizes 16 \
        --utd 0.01 --chunks 2 --sac-steps 3200 --num-minibatches 4 \
        --ppo-steps 6400                                                  # CPU smoke run

Compare ratios within one run on one card (docs/PERFORMANCE.md).
"""

import argparse
import json
import os
import subprocess
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(os.path.dirname(HERE))]


def peak_bytes() -> float:
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return float(stats.get("peak_bytes_in_use", float("nan")))


def run_ours(args, variant: str, batch: int) -> dict:
    """A method of ours; `METHOD@LEARNER` (e.g. her@td3) runs it with another learner, and
    `METHOD/no_restart` a PPO method without restarts after a terminal (session 22's rule)."""
    import jax

    from rerl_jax.config import TrainConfig
    from rerl_jax.train import make_train

    variant, _, option = variant.partition("/")
    if option not in ("", "no_restart"):
        raise SystemExit(f"unknown variant option /{option}; allowed: /no_restart")
    method, _, learner = variant.partition("@")
    off_policy = method in ("rerl", "her")
    cfg = TrainConfig(env=args.env, method=method, learner=learner, num_envs=batch,
                      batch_size=args.batch_size, updates_per_env_step=args.utd,
                      update_period=args.update_period if off_policy else 0,
                      region_capacity=args.capacity,
                      total_env_steps=batch * 10**6, iterations_per_chunk=1,
                      ppo=ppo_config(args, whole_episode=method == "sr",
                                     restart=option != "no_restart"))
    trainer = make_train(cfg)
    runner = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0), cfg.hp))
    start = time.perf_counter()
    runner, _ = jax.block_until_ready(trainer.train_chunk(runner, cfg.hp))
    first = time.perf_counter() - start
    times = []
    for _ in range(args.chunks):
        start = time.perf_counter()
        runner, _ = jax.block_until_ready(trainer.train_chunk(runner, cfg.hp))
        times.append(time.perf_counter() - start)
    steady = min(times)
    return {"steps_per_s": trainer.steps_per_iteration / steady,
            "compile_s": first - steady, "peak_gb": peak_bytes() / 1e9,
            "updates_per_iter": trainer.updates_per_iteration,
            "iter_s": steady}


def run_raw(args, batch: int) -> dict:
    from env_throughput import measure

    import envs

    env = envs.make(args.env)
    compile_s, rate = measure(env, batch, env.episode_length, repeats=2)
    return {"steps_per_s": rate, "compile_s": compile_s, "peak_gb": peak_bytes() / 1e9}


def _patch_brax_for_new_jax() -> None:
    """jax removed `device_put_replicated`, which brax 0.14.2's trainers call (one device)."""
    import jax
    import numpy as np

    if not hasattr(jax, "device_put_replicated"):
        def device_put_replicated(x, devices):
            return jax.device_put(jax.tree.map(lambda a: np.stack([a] * len(devices)), x),
                                  devices[0])
        jax.device_put_replicated = device_put_replicated


def run_sac(args, batch: int) -> dict:
    import functools


    _patch_brax_for_new_jax()
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    import envs

    env = envs.make(args.env)
    updates = max(1, round(args.utd * batch))
    rates = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            rates.append(float(metrics["training/sps"]))

    steps = args.sac_steps or batch * 40 * 3
    start = time.perf_counter()
    sac.train(environment=env, num_timesteps=steps, episode_length=env.episode_length,
              num_envs=batch, batch_size=args.batch_size, grad_updates_per_step=updates,
              num_evals=4, num_eval_envs=16, min_replay_size=batch, max_replay_size=batch * 200,
              network_factory=functools.partial(sac_networks.make_sac_networks,
                                                hidden_layer_sizes=(256, 256, 256)),
              progress_fn=progress)
    total = time.perf_counter() - start
    return {"steps_per_s": rates[-1] if rates else float("nan"), "compile_s": float("nan"),
            "peak_gb": peak_bytes() / 1e9, "updates_per_iter": updates, "total_s": total}


def ppo_config(args, whole_episode: bool = False, restart: bool = True):
    from rerl_jax.config import PPOConfig

    hidden = tuple(int(h) for h in args.ppo_hidden.split(","))
    # restart_on_terminal is named only when off, so this script runs in trees before it too.
    extra = {} if restart else {"restart_on_terminal": False}
    return PPOConfig(policy_hidden=hidden, value_hidden=hidden, unroll_length=args.unroll_length,
                     unrolls_per_update=0 if whole_episode else args.unrolls_per_update,
                     num_minibatches=args.num_minibatches, num_updates_per_batch=args.epochs,
                     **extra)


def run_brax_ppo(args, batch: int) -> dict:
    import functools


    _patch_brax_for_new_jax()
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    import envs
    from rerl_jax.config import HParams

    env = envs.make(args.env)
    cfg, hp = ppo_config(args), HParams()
    hidden = tuple(cfg.policy_hidden)
    rates = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            rates.append(float(metrics["training/sps"]))

    steps = args.ppo_steps or batch * env.episode_length * 8
    start = time.perf_counter()
    ppo.train(environment=env, num_timesteps=steps, episode_length=env.episode_length,
              num_envs=batch, unroll_length=cfg.unroll_length,
              batch_size=cfg.brax_batch_size(batch, env.episode_length),
              num_minibatches=cfg.num_minibatches,
              num_updates_per_batch=cfg.num_updates_per_batch, learning_rate=hp.ppo.lr,
              entropy_cost=hp.ppo.entropy_cost, discounting=hp.gamma,
              gae_lambda=hp.ppo.gae_lambda, clipping_epsilon=hp.ppo.clip_epsilon,
              max_grad_norm=hp.ppo.max_grad_norm, normalize_observations=True,
              num_evals=4, num_eval_envs=16,
              network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                                policy_hidden_layer_sizes=hidden,
                                                value_hidden_layer_sizes=hidden),
              progress_fn=progress)
    total = time.perf_counter() - start
    # Gradient steps per B·T env steps, as ours count them per iteration.
    updates = (env.episode_length // cfg.update_period(env.episode_length)
               * cfg.num_updates_per_batch * cfg.num_minibatches)
    return {"steps_per_s": rates[-1] if rates else float("nan"), "compile_s": float("nan"),
            "peak_gb": peak_bytes() / 1e9, "updates_per_iter": updates, "total_s": total}


VARIANTS = {"raw": run_raw, "sac": run_sac, "ppo": run_brax_ppo}


def single(args) -> None:
    variant, batch = args.single.split(":")
    batch = int(batch)
    fn = VARIANTS.get(variant)
    result = fn(args, batch) if fn else run_ours(args, variant, batch)
    print("RESULT " + json.dumps({"variant": variant, "batch": batch, **result}), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ant_maze")
    parser.add_argument("--batch-sizes", default="4096,16384")
    parser.add_argument("--variants", default="raw,rerl,her,sac,rerl_ppo,sr,ppo")
    parser.add_argument("--utd", type=float, default=1 / 256,
                        help="gradient steps per env step, for ours and brax SAC alike")
    parser.add_argument("--batch-size", type=int, default=256, help="minibatch size")
    parser.add_argument("--update-period", type=int, default=0,
                        help="off-policy update period in env steps per env (0 = per episode)")
    parser.add_argument("--capacity", type=int, default=2000, help="C per region")
    parser.add_argument("--chunks", type=int, default=2, help="timed chunks after the first")
    parser.add_argument("--sac-steps", type=int, default=0, help="brax SAC env steps")
    parser.add_argument("--unroll-length", type=int, default=10, help="PPO unroll length")
    parser.add_argument("--unrolls-per-update", type=int, default=5,
                        help="PPO unrolls per env between updates (rerl_ppo and brax ppo)")
    parser.add_argument("--num-minibatches", type=int, default=32, help="PPO minibatches")
    parser.add_argument("--epochs", type=int, default=4, help="PPO num_updates_per_batch")
    parser.add_argument("--ppo-hidden", default="256,256",
                        help="hidden widths of policy and value, ours and brax PPO alike")
    parser.add_argument("--ppo-steps", type=int, default=0,
                        help="brax PPO env steps (default 8 episodes of B envs)")
    parser.add_argument("--timeout", type=int, default=900, help="seconds per variant")
    parser.add_argument("--single", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.single:
        return single(args)

    import jax

    print(f"device: {jax.devices()[0].device_kind}; env {args.env}; UTD {args.utd:g}; "
          f"minibatch {args.batch_size}; C {args.capacity}; PPO unroll {args.unroll_length} x "
          f"{args.unrolls_per_update} per update, {args.num_minibatches} minibatches, "
          f"{args.epochs} epochs, hidden {args.ppo_hidden}", flush=True)
    rows = []
    for batch in [int(b) for b in args.batch_sizes.split(",")]:
        for variant in args.variants.split(","):
            cmd = [sys.executable, os.path.abspath(__file__), "--single", f"{variant}:{batch}"]
            cmd += [a for a in sys.argv[1:]]
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
                lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
                if lines:
                    row = json.loads(lines[-1][7:])
                else:
                    tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
                    row = {"variant": variant, "batch": batch, "error": " | ".join(tail)}
            except subprocess.TimeoutExpired:
                row = {"variant": variant, "batch": batch, "error": f"timeout {args.timeout}s"}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| variant | B | env steps/s | vs brax SAC | vs brax PPO | vs raw env | compile s |"
          " peak GB | grad steps/iter |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        if "error" in row:
            print(f"| {row['variant']} | {row['batch']} | error: {row['error'][:80]} |")
            continue
        same = {r["variant"]: r for r in rows if r["batch"] == row["batch"] and "error" not in r}
        print(f"| {row['variant']} | {row['batch']} | {row['steps_per_s']:,.0f} | "
              f"{_ratio(row, same, 'sac')} | {_ratio(row, same, 'ppo')} | "
              f"{_ratio(row, same, 'raw')} | "
              f"{row['compile_s']:.1f} | {row['peak_gb']:.2f} | "
              f"{row.get('updates_per_iter', '')} |")


def _ratio(row: dict, same_batch: dict, reference: str) -> str:
    if reference not in same_batch:
        return "n/a"
    return f"{row['steps_per_s'] / same_batch[reference]['steps_per_s']:.2f}"


if __name__ == "__main__":
    main()
