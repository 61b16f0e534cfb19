"""How far the normaliser fold alone moves the PPO policy (PPOConfig.normaliser_update).

PPO's probability ratio ρ = π_new(u|s)/π_old(u|s) starts at 1 only if the update sees the
inputs as the collecting policy saw them. Folded before the update (brax's order), the running
statistics move first, and with them the policy. This collects --periods update periods of
--period steps on --num-envs envs of --env with the initial policy (restarts after a
terminal, as the trainer's PPO), folds each period's data into the normaliser as the trainer
does, and prints, per period, the approx KL mean((ρ − 1) − log ρ) and the share of samples
with |ρ − 1| > 0.2 (PPO's clip) between the policy before and after the fold: no gradient step.

    python experiments/bench/ppo_normaliser_kl.py --env free_ant --num-envs 64 --periods 25

Bad input: one line on stderr, exit code 2.
"""

import argparse
import sys


class InputError(ValueError):
    pass


def parse_args(argv):
    import envs

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="free_ant", help=f"one of {', '.join(envs.names())}")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--period", type=int, default=20, help="env steps per update")
    parser.add_argument("--periods", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.env not in envs.names():
        raise InputError(f"--env must be one of {', '.join(envs.names())}, got {args.env!r}")
    for name in ("num_envs", "period", "periods"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got "
                             f"{getattr(args, name)}")
    return args


def make_period(env, num_envs: int, period: int):
    """period(learner, env_state, start, key) -> (folded learner, env_state, kl, clipped): one
    collection of `period` steps of `num_envs` envs with `learner`, then the trainer's fold of
    it (ppo.observe, a terminal's achieved goal left out); kl and clipped compare the policy
    before the fold with the policy after it on the collected (s, u)."""
    import jax
    import jax.numpy as jnp

    from rerl_jax import rollout
    from rerl_jax.agents import ppo

    def acting(learner):
        def batched(obs, goals, anti_goals, key):
            keys = jax.random.split(key, obs.shape[0])
            out = jax.vmap(ppo.act, in_axes=(None, 0, 0, 0, 0, None, None))(
                learner, obs, goals, anti_goals, keys, None, False)
            return out.action, (out.raw_action, out.log_prob)
        return batched

    def log_prob(learner, obs, goal, anti_goal, raw_action):
        policy, _ = ppo._networks(learner.cfg, learner.action_size)
        obs, goal, _, policy_anti = ppo._inputs(learner, obs, goal, anti_goal)
        params = policy.apply(learner.params.policy, obs, goal, policy_anti)
        return ppo._distribution(learner.cfg, learner.action_size).log_prob(params, raw_action)

    per_step = jax.vmap(jax.vmap(log_prob, in_axes=(None, 0, 0, 0, 0)),
                        in_axes=(None, 0, None, None, 0))  # over (L, B)

    @jax.jit
    def run(learner, env_state, start, key):
        goals, anti_goals = start.info["target"], start.info["start"]
        env_state, steps = rollout.unroll(env, env_state, goals, anti_goals, acting(learner),
                                          key, period, restart=start)
        raw_actions, _ = steps.extras
        achieved_live = None if steps.restarted is None else ~steps.restarted
        folded = ppo.observe(learner, steps.obs, steps.achieved, None, achieved_live)
        log_ratio = (per_step(folded, steps.obs, goals, anti_goals, raw_actions)
                     - per_step(learner, steps.obs, goals, anti_goals, raw_actions))
        ratio = jnp.exp(log_ratio)
        return (folded, env_state, jnp.mean(ratio - 1.0 - log_ratio),
                jnp.mean(jnp.abs(ratio - 1.0) > 0.2))

    return run


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import jax

    import envs
    from rerl_jax import rollout
    from rerl_jax.agents import ppo
    from rerl_jax.config import HParams, PPOConfig

    env = envs.make(args.env)
    key = jax.random.PRNGKey(args.seed)
    init_key, reset_key, key = jax.random.split(key, 3)
    learner = ppo.init(init_key, env.observation_size, env.goal_size, env.action_size,
                       PPOConfig(), HParams())
    start = rollout.reset_envs(env, reset_key, args.num_envs)
    run = make_period(env, args.num_envs, args.period)
    print(f"{args.env}: {args.num_envs} envs, the initial PPO policy (PPOConfig defaults), "
          f"periods of {args.period} steps; {jax.devices()[0].device_kind}")
    print("| period | approx KL from the fold alone | share outside the clip 0.2 |")
    print("|---|---|---|")
    env_state = start
    for period in range(1, args.periods + 1):
        key, sub = jax.random.split(key)
        learner, env_state, kl, clipped = run(learner, env_state, start, sub)
        print(f"| {period} | {float(kl):.3g} | {float(clipped):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
