"""The trainer: `make_train(cfg)` -> one compiled `lax.scan` over iterations.

One iteration = one episode of each of the B env slots (DESIGN §4, Algorithm 2):

  reset (tasks g*, φ(s_0)) → proposer: temperature ι, region per env (Eq. 5), goal and
  anti-goal (Eq. 9–11), relabel → rollout (a nested scan over T) → bootstrap value at the
  horizon → memory insert with episodic values (Eq. 12) → normaliser update → a scan of K
  gradient steps on minibatches from the memories used this iteration → metrics.

Everything above is inside `train_chunk`, which scans `iterations_per_chunk` iterations; the
host loops over chunks (evaluation, logging). The carry is `RunnerState`. Methods plug in a
goal proposer and a reward; the learner here is DDPG (the PPO side is a later issue).
"""

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import envs
from rerl_jax import memory as mem
from rerl_jax import methods
from rerl_jax.agents import ddpg
from rerl_jax.config import ConfigError, HParams, TrainConfig, validate
from rerl_jax.evaluate import EvalResult, make_evaluate
from rerl_jax.methods.base import GoalState, Proposal, ProposerContext, Tasks
from rerl_jax.rollout import reset_envs, run_episode, set_targets


@struct.dataclass
class RunnerState:
    """The carry of the training scan."""

    learner: ddpg.DDPGState
    memory: mem.RegionMemory
    goals: GoalState
    key: jax.Array  # PRNG key, split where used
    iteration: jax.Array  # () int32 iterations done
    proposal: Proposal  # the latest iteration's conditioning (for goal plots); zeros at init


class Trainer(NamedTuple):
    """What `make_train` builds. `init`, `train_chunk` and `evaluate` are jitted; the `*_fn`
    fields are the same functions unjitted, for callers that vmap them (sweeps) or wrap them."""

    cfg: TrainConfig
    env: Any
    method: methods.Method
    init: Any  # (key, hp) -> RunnerState
    train_chunk: Any  # (RunnerState, hp) -> (RunnerState, metrics {name: (I,)})
    evaluate: Any  # (RunnerState, key) -> EvalResult
    init_fn: Any
    train_chunk_fn: Any
    evaluate_fn: Any
    num_iterations: int  # iterations of the whole run
    steps_per_iteration: int  # B · T env steps
    updates_per_iteration: int  # K gradient steps


def make_env(cfg: TrainConfig):
    """The env of `cfg`, with its overrides (ConfigError names what is allowed)."""
    try:
        return envs.make(cfg.env, **cfg.env_overrides())
    except ValueError as err:
        raise ConfigError(str(err)) from None


def make_train(cfg: TrainConfig) -> Trainer:
    """Build the compiled pieces of a run. Raises ConfigError / ValueError on bad input."""
    validate(cfg)
    try:
        method = methods.get(cfg.method)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    env = make_env(cfg)
    num_envs, horizon = cfg.num_envs, env.episode_length
    goal_size, obs_size, action_size = env.goal_size, env.observation_size, env.action_size
    num_regions = cfg.num_regions if method.uses_regions else 1
    capacity = cfg.region_capacity if method.uses_regions else cfg.region_capacity * cfg.num_regions
    steps_per_iteration = num_envs * horizon
    # Whole chunks: the budget is rounded up to a multiple of iterations_per_chunk.
    chunk = cfg.iterations_per_chunk
    num_iterations = math.ceil(math.ceil(cfg.total_env_steps / steps_per_iteration) / chunk) * chunk
    num_updates = max(1, round(cfg.updates_per_env_step * steps_per_iteration))  # K >= 1
    threshold = float(env.goal_threshold)
    key_resolution = cfg.key_resolution or threshold
    ctx = ProposerContext(cfg=cfg, num_regions=num_regions, threshold=threshold,
                          key_resolution=key_resolution)
    # The critic's target clip follows the method's reward range (HER: [−1/(1−γ), 0]).
    reward_min, reward_max = method.reward_range
    ddpg_cfg = dataclasses.replace(cfg.ddpg, reward_min=reward_min, reward_max=reward_max)
    evaluate_fn = make_evaluate(env, cfg.eval_episodes_per_goal, method.eval_anti_goal)

    def policy(learner, hp, deterministic):
        def batched(obs, goals, anti_goals, key):
            keys = jax.random.split(key, obs.shape[0])
            act = jax.vmap(ddpg.act, in_axes=(None, 0, 0, 0, 0, None, None))
            return act(learner, obs, goals, anti_goals, keys, hp, deterministic)
        return batched

    def init(key: jax.Array, hp: HParams) -> RunnerState:
        learner_key, key = jax.random.split(key)
        memory = mem.RegionMemory.create(
            num_regions=num_regions, capacity=capacity, episode_length=horizon,
            obs_size=obs_size, action_size=action_size, goal_size=goal_size, num_envs=num_envs,
        )
        goals = GoalState(
            region_goals=jnp.zeros((num_regions, goal_size)),
            region_goal_valid=jnp.zeros(num_regions, bool),
        )
        learner = ddpg.init(learner_key, obs_size, goal_size, action_size, ddpg_cfg, hp)
        zeros_bg = jnp.zeros((num_envs, goal_size))
        proposal = Proposal(region_ids=jnp.zeros(num_envs, jnp.int32), goals=zeros_bg,
                            anti_goals=zeros_bg, targets=zeros_bg, temperature=jnp.zeros(()),
                            region_probs=jnp.zeros(num_regions))
        return RunnerState(learner=learner, memory=memory, goals=goals, key=key,
                           iteration=jnp.zeros((), jnp.int32), proposal=proposal)

    def iteration(runner: RunnerState, hp: HParams):
        hp = method.adjust(hp)
        key, reset_key, propose_key, rollout_key, update_key = jax.random.split(runner.key, 5)
        env_state = reset_envs(env, reset_key, num_envs)
        tasks = Tasks(targets=env_state.info["target"], starts=env_state.info["start"])
        progress = runner.iteration.astype(jnp.float32) / max(1, num_iterations - 1)
        first = runner.iteration == 0
        learner = runner.learner

        def value_fn(obs, goals, anti_goals):
            """Learner's V(s, g, ḡ), clipped to the critic's return range like its targets."""
            flat = lambda x: x.reshape(-1, x.shape[-1])  # noqa: E731
            values = jax.vmap(ddpg.value, in_axes=(None, 0, 0, 0))(
                learner, flat(obs), flat(goals), flat(anti_goals))
            low, high = ddpg.return_bounds(ddpg_cfg, hp.gamma)
            return jnp.clip(values, low, high).reshape(obs.shape[:-1])

        proposal, goal_state, memory = method.propose(
            ctx, runner.memory, runner.goals, tasks, propose_key, hp, progress, first, value_fn)
        env_state = set_targets(env_state, proposal.targets)

        episode = run_episode(env, env_state, proposal.goals, proposal.anti_goals,
                              policy(learner, hp, False), rollout_key)
        traj = episode.trajectory
        traj = traj._replace(bootstrap_value=value_fn(traj.obs[:, -1], traj.goal, traj.anti_goal))
        memory = mem.insert(memory, traj, proposal.region_ids, gamma=hp.gamma,
                            threshold=threshold, key_resolution=key_resolution,
                            monte_carlo=cfg.monte_carlo_values, reward_fn=method.reward)
        learner = ddpg.observe(learner, traj.obs.reshape(-1, obs_size),
                               traj.achieved.reshape(-1, goal_size))

        # Minibatches come from the regions used this iteration, in proportion to their use.
        region_weights = jnp.zeros(num_regions).at[proposal.region_ids].add(1.0)

        def gradient_step(learner, step_key):
            batch = mem.sample(memory, step_key, cfg.batch_size, region_weights, hp.her_prob,
                               gamma=hp.gamma, threshold=threshold, reward_fn=method.reward,
                               relabelled_value=cfg.relabelled_episodic)
            return ddpg.update(learner, batch, hp)

        learner, update_metrics = jax.lax.scan(
            gradient_step, learner, jax.random.split(update_key, num_updates))

        max_values, region_valid = mem.region_max_values(memory)
        metrics = {
            "success": episode.success.mean(),
            "intrinsic_success": episode.reached_goal.mean(),
            "final_distance": episode.final_distance.mean(),
            "temperature": proposal.temperature,
            "goal_to_target": jnp.linalg.norm(proposal.goals - proposal.targets, axis=-1).mean(),
            **{name: value.mean() for name, value in update_metrics.items()},
        }
        for n in range(num_regions):
            metrics[f"region{n}/size"] = memory.valid[n].sum().astype(jnp.float32)
            metrics[f"region{n}/max_value"] = jnp.where(region_valid[n], max_values[n], jnp.nan)
            metrics[f"region{n}/prob"] = proposal.region_probs[n]
        runner = RunnerState(learner=learner, memory=memory, goals=goal_state, key=key,
                             iteration=runner.iteration + 1, proposal=proposal)
        return runner, metrics

    def train_chunk(runner: RunnerState, hp: HParams):
        return jax.lax.scan(lambda r, _: iteration(r, hp), runner, None,
                            length=cfg.iterations_per_chunk)

    def evaluate(runner: RunnerState, key: jax.Array) -> EvalResult:
        return evaluate_fn(policy(runner.learner, cfg.hp, True), key)

    return Trainer(cfg=cfg, env=env, method=method, init=jax.jit(init),
                   train_chunk=jax.jit(train_chunk), evaluate=jax.jit(evaluate),
                   init_fn=init, train_chunk_fn=train_chunk, evaluate_fn=evaluate,
                   num_iterations=num_iterations, steps_per_iteration=steps_per_iteration,
                   updates_per_iteration=num_updates)


def replace_hparams(cfg: TrainConfig, **values) -> TrainConfig:
    """A copy of `cfg` with some `HParams` fields replaced."""
    return dataclasses.replace(cfg, hp=cfg.hp.replace(**values))
