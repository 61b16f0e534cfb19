"""Throughput of a vmapped sweep (issue 7): K seeds as one compiled program vs one run.

Variants, each in its own process (so compile caches and peak memory are its own):
  one run        `trainer.train_chunk` of one run on one device (what `rerl-jax train` runs)
  sweep, 1 dev   K runs as `jit(vmap(train_chunk_fn))` on one device (rerl_jax.sweep)
  sweep, all     the same K runs sharded over every local device (skipped with one device)
Env steps/s count every run's steps (K · B · T per iteration), over steady chunks (after
compile; the best of --chunks). Targets: sweep on one device ≥ 6× one run at the same B;
all devices ≥ 1.8× one device on two GPUs.

    python experiments/bench/sweep_throughput.py                              # GPU defaults
    python experiments/bench/sweep_throughput.py --env point_nd --num-envs 8 --seeds 3 \
        --capacity 16 --chunks 1 --fake-cpu-devices 2                         # CPU smoke run
"""

import argparse
import json
import os
import subprocess
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [ROOT]


def config(args):
    import dataclasses

    from rerl_jax.cli import env_defaults

    cfg = env_defaults(args.env, args.method)
    changes = dict(method=args.method, num_envs=args.num_envs, iterations_per_chunk=1,
                   total_env_steps=args.num_envs * 10**6)
    for name in ("capacity", "batch_size", "utd"):
        value = getattr(args, name)
        if value is not None:
            field = {"capacity": "region_capacity", "utd": "updates_per_env_step"}.get(name, name)
            changes[field] = value
    if args.small_nets:
        from rerl_jax.config import DDPGConfig

        changes["ddpg"] = DDPGConfig(actor_hidden=(16,), critic_hidden=(16,))
    return dataclasses.replace(cfg, **changes)


def peak_gb() -> float:
    import jax

    peaks = [(d.memory_stats() or {}).get("peak_bytes_in_use", float("nan"))
             for d in jax.local_devices()]
    return max(peaks) / 1e9


def timed(step, state, chunks: int):
    """(compile + first chunk s, best steady chunk s, state) of `state = step(state)`."""
    import jax

    start = time.perf_counter()
    state = jax.block_until_ready(step(state))
    first = time.perf_counter() - start
    times = []
    for _ in range(chunks):
        start = time.perf_counter()
        state = jax.block_until_ready(step(state))
        times.append(time.perf_counter() - start)
    return first, min(times), state


def measure(args) -> dict:
    """One variant, in this process: a JSON-able row."""
    import jax

    from rerl_jax import sweep

    cfg = config(args)
    if args.variant == "one":
        from rerl_jax.train import make_train

        trainer = make_train(cfg)
        runner = jax.block_until_ready(trainer.init(jax.random.PRNGKey(0), cfg.hp))
        first, steady, _ = timed(lambda r: trainer.train_chunk(r, cfg.hp)[0], runner,
                                 args.chunks)
        runs, devices = 1, 1
    else:
        devices = jax.local_devices() if args.variant == "all" else jax.local_devices()[:1]
        runs = args.seeds
        program = sweep.compile_sweep(cfg, runs, devices=devices)
        trainer = program.trainer
        seeds = list(range(runs))
        init_keys, _, hps = program.place(sweep.stack_runs([cfg.hp] * runs, seeds,
                                                           program.num_slots))
        runners = jax.block_until_ready(program.init(init_keys, hps))
        first, steady, _ = timed(lambda r: program.train_chunk(r, hps)[0], runners, args.chunks)
        devices = len(devices)
    steps = runs * trainer.steps_per_iteration
    return {"variant": args.variant, "runs": runs, "devices": devices,
            "steps_per_s": steps / steady, "iter_s": steady, "compile_s": first - steady,
            "peak_gb": peak_gb(), "device": jax.devices()[0].device_kind,
            "num_envs": cfg.num_envs, "env": cfg.env, "method": cfg.method}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="point_maze")
    parser.add_argument("--method", default="rerl")
    parser.add_argument("--num-envs", type=int, default=1024, help="B of every run")
    parser.add_argument("--seeds", type=int, default=12, help="K runs in the sweep")
    parser.add_argument("--chunks", type=int, default=3, help="steady chunks timed")
    parser.add_argument("--capacity", type=int, default=None, help="C (default: env config)")
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--utd", type=float, default=None, help="updates per env step")
    parser.add_argument("--small-nets", action="store_true", help="16-unit nets (CPU smoke)")
    parser.add_argument("--fake-cpu-devices", type=int, default=0,
                        help="CPU only: split the host into this many XLA devices")
    parser.add_argument("--variant", choices=["one", "sweep", "all"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.variant:
        print("RESULT " + json.dumps(measure(args)), flush=True)
        return
    env = dict(os.environ)
    if args.fake_cpu_devices:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count="
                            f"{args.fake_cpu_devices}").strip()
        env["JAX_PLATFORMS"] = "cpu"
    rows = []
    for variant in ("one", "sweep", "all"):
        done = subprocess.run([sys.executable, __file__, *sys.argv[1:], "--variant", variant],
                              env=env, capture_output=True, text=True)
        lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
        if done.returncode or not lines:
            print(f"{variant}: failed\n{done.stderr[-2000:]}", file=sys.stderr)
            continue
        row = json.loads(lines[-1][len("RESULT "):])
        if variant == "all" and row["devices"] == 1:
            continue  # one device: nothing to compare
        rows.append(row)
    if not rows:
        sys.exit(1)
    base = {r["variant"]: r["steps_per_s"] for r in rows}
    print(f"\nsweep throughput: {rows[0]['env']} / {rows[0]['method']}, B = {rows[0]['num_envs']}"
          f" per run, card {rows[0]['device']}")
    print("| variant | runs | devices | env steps/s (all runs) | × one run | × sweep on 1 device |"
          " per-run steps/s | iteration s | compile s | peak GB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    names = {"one": "one run", "sweep": "sweep, 1 device", "all": "sweep, all devices"}
    for r in rows:
        vs_one = r["steps_per_s"] / base["one"] if "one" in base else float("nan")
        vs_sweep = r["steps_per_s"] / base["sweep"] if "sweep" in base else float("nan")
        print(f"| {names[r['variant']]} | {r['runs']} | {r['devices']} | {r['steps_per_s']:,.0f} |"
              f" {vs_one:.2f} | {vs_sweep:.2f} | {r['steps_per_s'] / r['runs']:,.0f} | "
              f"{r['iter_s']:.3f} | {r['compile_s']:.1f} | {r['peak_gb']:.2f} |")
    if "one" in base and "sweep" in base:
        ratio = base["sweep"] / base["one"]
        print(f"target sweep ≥ 6× one run: {ratio:.2f}× ({'met' if ratio >= 6 else 'not met'})")
    if "all" in base and "sweep" in base:
        ratio = base["all"] / base["sweep"]
        print(f"target all devices ≥ 1.8× one device (two GPUs): {ratio:.2f}× "
              f"({'met' if ratio >= 1.8 else 'not met'})")


if __name__ == "__main__":
    main()
