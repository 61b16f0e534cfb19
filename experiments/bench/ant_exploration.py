"""How much of an ant's episode the off-policy learners' exploration keeps alive (issue 12).

DDPG's and TD3's collection (rerl_jax/agents/ddpg.py `act`) is π(s, g, ḡ) plus N(0, σ²) noise,
clipped, and with probability p a uniform random action instead, drawn per env and step. On
the ants a flip ends the episode and every step after it is masked out of the memory, so the
share of envs that flip and the live steps per episode say how much of the env steps a run
pays for reach the learner. This runs the exploration around a zero actor (what an untrained
actor with a small output is close to) on --num-envs envs of --env for one episode of --steps
steps, for each (σ, p) of --noise × --random-probs:

    python experiments/bench/ant_exploration.py --env free_ant --noise 0.2 \
        --random-probs 0.3,0.1,0.05,0

and prints, per pair: the share of envs that terminated, the mean live steps per episode and
the share of env steps that are live. Bad input: one line on stderr, exit code 2.
"""

import argparse
import sys
import time

ANTS = ("free_ant", "ant_maze")


class InputError(ValueError):
    pass


def floats(text: str, name: str, low: float, high: float) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{name} must be a comma list of numbers, got {text!r}") from None
    if not values or not all(low <= v <= high for v in values):
        raise InputError(f"{name} must be numbers in [{low:g}, {high:g}], got {text!r}")
    return values


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="free_ant", help=f"one of {', '.join(ANTS)}")
    parser.add_argument("--num-envs", type=int, default=128)
    parser.add_argument("--steps", type=int, default=500, help="episode length T")
    parser.add_argument("--noise", default="0.2", help="comma list of σ")
    parser.add_argument("--random-probs", default="0.3,0.1,0", help="comma list of p")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.env not in ANTS:
        raise InputError(f"--env must be one of {', '.join(ANTS)}, got {args.env!r}")
    if args.num_envs < 1 or args.steps < 1:
        raise InputError(f"--num-envs and --steps must be >= 1, got {args.num_envs}, "
                         f"{args.steps}")
    args.noise = floats(args.noise, "--noise", 0.0, 10.0)
    args.random_probs = floats(args.random_probs, "--random-probs", 0.0, 1.0)
    return args


def make_rollout(env, num_envs: int, steps: int):
    """rollout(key, σ, p) -> done (steps, num_envs), one compiled program for every (σ, p)."""
    import jax
    import jax.numpy as jnp

    action_size = env.action_size

    def explore(key, sigma, p_random):
        noise_key, coin_key, random_key = jax.random.split(key, 3)
        noisy = jnp.clip(sigma * jax.random.normal(noise_key, (num_envs, action_size)), -1, 1)
        uniform = jax.random.uniform(random_key, (num_envs, action_size), minval=-1, maxval=1)
        coin = jax.random.uniform(coin_key, (num_envs, 1)) < p_random
        return jnp.where(coin, uniform, noisy)

    @jax.jit
    def rollout(key, sigma, p_random):
        reset_key, key = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))

        def one(state, key):
            state = jax.vmap(env.step)(state, explore(key, sigma, p_random))
            return state, state.done

        _, done = jax.lax.scan(one, state, jax.random.split(key, steps))
        return done  # (steps, num_envs): 1 from the first unhealthy step on

    return rollout


def episode(rollout, num_envs: int, steps: int, sigma: float, p_random: float, seed: int):
    """One episode under the exploration around a zero actor: (share of envs terminated, mean
    live steps, share of live steps)."""
    import jax
    import numpy as np

    done = np.asarray(rollout(jax.random.PRNGKey(seed), sigma, p_random)) > 0
    # Step t is live iff the state it starts from is not done (docs/ALGORITHM.md §8a).
    live = np.concatenate([np.ones((1, num_envs), bool), ~done[:-1]], axis=0).sum(axis=0)
    return float(done[-1].mean()), float(live.mean()), float(live.mean() / steps)


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import jax

    import envs

    env = envs.make(args.env, episode_length=args.steps)
    rollout = make_rollout(env, args.num_envs, args.steps)
    print(f"{args.env}: {args.num_envs} envs, one episode of {args.steps} steps, a zero actor "
          f"plus the exploration; {jax.devices()[0].device_kind}")
    print("| σ | p (uniform random) | envs terminated | live steps / episode | live share | s |")
    print("|---|---|---|---|---|---|")
    for sigma in args.noise:
        for p_random in args.random_probs:
            began = time.perf_counter()
            ended, live, share = episode(rollout, args.num_envs, args.steps, sigma, p_random,
                                         args.seed)
            print(f"| {sigma:g} | {p_random:g} | {ended:.2f} | {live:.0f} | {share:.2f} | "
                  f"{time.perf_counter() - began:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
