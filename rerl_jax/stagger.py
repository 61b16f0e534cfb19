"""Staggered proposal groups (`TrainConfig.proposal_groups`, issue 13): more goal proposals per
env step at the same batch.

Without groups an iteration is one synchronous episode of all B envs, so the proposer runs once
per B·T env steps (20 times in a 4 M-step run at B = 1024, T = 200). With S groups of M = B/S
envs whose episodes are offset by one period P = T/S, every env still steps every period, and
at the end of period k group k's episode is whole: it is assembled, bootstrapped and inserted;
group k's envs reset and the proposer chooses their next goals on the memory as it now stands;
then the period's gradient steps run. The proposer runs S times per B·T env steps, each time
for M envs, while B envs step in parallel.

An iteration is still B·T env steps (S periods), so budgets, chunks and schedules read as
without groups; its episode metrics are means over the whole episodes that ended in it.

The cycle's buffer: period k's steps of all B envs go to slot k of a ring of S periods (leaves
(S, P, B, ...)). Group k's episode began after period k of the previous cycle, so it is slots
k+1, …, S−1, 0, …, k in that order.

The start: every env resets in `init` and takes one proposal for all B with first = True (RERL
seeds region e mod N). Group S−1's first episode is whole; groups 0..S−2 end theirs after k+1
periods of iteration 0. Those partial episodes are neither stored nor counted ((S−1)/2 periods
of the B envs' steps, once). Until the memory holds an episode the proposer is called with
first = True, as in a synchronous run's first iteration.
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from rerl_jax import memory as mem
from rerl_jax.methods.base import Proposal, Tasks
from rerl_jax.rollout import (
    EPISODE_METRICS,
    EpisodeStart,
    Steps,
    assemble_episode,
    episode_metrics,
    reset_envs,
    set_targets,
)


@struct.dataclass
class StaggerState:
    """The envs between periods (in `RunnerState.stagger`)."""

    env_state: Any  # brax State of the B envs, mid-episode
    buffer: Steps  # the cycle's periods, leaves (S, P, B, ...)
    start: EpisodeStart  # (B, ...) each env's current episode at its reset
    reached: jax.Array  # (B,) bool, g reached this episode (rerl.after_goal = target)
    whole: jax.Array  # (S,) bool, the group's current episode began at a period's end


def _rows(x, group, size):
    """Rows [group·size, (group+1)·size) of x's leading axis (group traced)."""
    return jax.lax.dynamic_slice_in_dim(x, group * size, size, axis=0)


def _set_rows(x, new, group, size):
    return jax.lax.dynamic_update_slice_in_dim(x, new.astype(x.dtype), group * size, axis=0)


def group_episode_steps(buffer: Steps, group, num_groups: int, size: int) -> Steps:
    """Group `group`'s episode (T, M, ...) from the cycle's buffer (S, P, B, ...): slots
    group+1, …, S−1, 0, …, group, envs [group·M, (group+1)·M)."""
    order = (group + 1 + jnp.arange(num_groups)) % num_groups

    def gather(leaf):
        leaf = jnp.take(leaf, order, axis=0)
        leaf = jax.lax.dynamic_slice_in_dim(leaf, group * size, size, axis=2)
        return leaf.reshape((-1,) + leaf.shape[2:])

    return jax.tree.map(gather, buffer)


def make_staggered(*, env, method, ctx, learner, insert: Callable, num_envs: int,
                   num_groups: int, num_iterations: int, capacity: int, num_regions: int):
    """(init, run_iteration) of a trainer with `num_groups` proposal groups.

    init(key, learner_state, memory, goal_state, hp) -> (StaggerState, Proposal (B),
        goal_state, memory): reset every env and propose for all of them (first = True).
    run_iteration(learner_state, memory, goal_state, stagger, proposal, iteration, key, hp)
        -> (learner_state, memory, goal_state, stagger, proposal, metrics {name: ()}):
        the S periods of one iteration (hp as `method.adjust` left it).
    """
    horizon = env.episode_length
    period, size = horizon // num_groups, num_envs // num_groups
    threshold = float(env.goal_threshold)
    retargets = ctx.cfg.rerl.after_goal == "target"
    achieved_fn = jax.vmap(env.achieved_goal)

    def start_of(state, targets):
        return EpisodeStart(targets=targets, starts=state.info["start"],
                            achieved=achieved_fn(state), done=state.done)

    def value_fn(learner_state, hp):
        return lambda obs, goals, anti: learner.value(learner_state, hp, obs, goals, anti)

    def collect(learner_state, hp, env_state, proposal, reached, key):
        return learner.collect(learner_state, hp, env_state, proposal.goals,
                               proposal.anti_goals, key, period,
                               proposal.targets if retargets else None, reached)

    def init(key, learner_state, memory, goal_state, hp):
        reset_key, propose_key, probe_key = jax.random.split(key, 3)
        env_state = reset_envs(env, reset_key, num_envs)
        tasks = Tasks(targets=env_state.info["target"], starts=env_state.info["start"])
        proposal, goal_state, memory = method.propose(
            ctx, memory, goal_state, tasks, propose_key, hp, jnp.zeros(()), jnp.array(True),
            value_fn(learner_state, hp))
        env_state = set_targets(env_state, proposal.targets)
        reached = jnp.zeros(num_envs, bool)
        shapes = jax.eval_shape(
            lambda: collect(learner_state, hp, env_state, proposal, reached, probe_key)[1])
        buffer = jax.tree.map(lambda s: jnp.zeros((num_groups,) + s.shape, s.dtype), shapes)
        stagger = StaggerState(env_state=env_state, buffer=buffer,
                               start=start_of(env_state, proposal.targets), reached=reached,
                               whole=jnp.arange(num_groups) == num_groups - 1)
        return stagger, proposal, goal_state, memory

    def run_period(carry, inputs, hp, iteration):
        learner_state, memory, goal_state, stagger, proposal = carry
        group, key = inputs
        collect_key, reset_key, propose_key, learn_key = jax.random.split(key, 4)
        rows = lambda x: _rows(x, group, size)  # noqa: E731

        env_state, steps = collect(learner_state, hp, stagger.env_state, proposal,
                                   stagger.reached, collect_key)
        learner_state = learner.observe(learner_state, steps, stagger.env_state.done)
        reached = steps.reached[-1] if retargets else stagger.reached
        buffer = jax.tree.map(lambda b, x: b.at[group].set(x), stagger.buffer,
                              steps)

        # Group `group`'s episode is complete: assemble, bootstrap, store (if whole).
        group_proposal = Proposal(region_ids=rows(proposal.region_ids),
                                  goals=rows(proposal.goals), anti_goals=rows(proposal.anti_goals),
                                  targets=rows(proposal.targets),
                                  temperature=proposal.temperature,
                                  region_probs=proposal.region_probs)
        episode = assemble_episode(
            threshold, jax.tree.map(rows, stagger.start), jax.tree.map(rows, env_state),
            group_episode_steps(buffer, group, num_groups, size), group_proposal.goals,
            group_proposal.anti_goals)
        traj = episode.trajectory
        traj = traj._replace(bootstrap_value=learner.value(
            learner_state, hp, traj.obs[:, -1], traj.goal, traj.anti_goal))
        whole = stagger.whole[group]
        write_rows = mem.plan_writes(memory.pointer, group_proposal.region_ids, capacity)[0]
        dropped = jnp.where(whole, (write_rows >= num_regions).mean(), 0.0)
        memory = jax.lax.cond(
            whole, lambda m: insert(m, traj, group_proposal.region_ids, hp), lambda m: m, memory)
        if method.observe is not None:
            goal_state = jax.lax.cond(
                whole, lambda s: method.observe(ctx, s, episode, group_proposal, hp),
                lambda s: s, goal_state)

        # Its envs reset and take their next proposal, on the memory as it now stands.
        fresh = reset_envs(env, reset_key, size)
        tasks = Tasks(targets=fresh.info["target"], starts=fresh.info["start"])
        progress = ((iteration * num_groups + group).astype(jnp.float32)
                    / max(1, num_iterations * num_groups - 1))
        new, goal_state, memory = method.propose(
            ctx, memory, goal_state, tasks, propose_key, hp, progress, ~jnp.any(memory.valid),
            value_fn(learner_state, hp))
        fresh = set_targets(fresh, new.targets)
        set_rows = lambda x, y: _set_rows(x, y, group, size)  # noqa: E731
        stagger = StaggerState(
            env_state=jax.tree.map(set_rows, env_state, fresh), buffer=buffer,
            start=jax.tree.map(set_rows, stagger.start, start_of(fresh, new.targets)),
            reached=set_rows(reached, jnp.zeros(size, bool)),
            whole=stagger.whole.at[group].set(True))
        proposal = Proposal(region_ids=set_rows(proposal.region_ids, new.region_ids),
                            goals=set_rows(proposal.goals, new.goals),
                            anti_goals=set_rows(proposal.anti_goals, new.anti_goals),
                            targets=set_rows(proposal.targets, new.targets),
                            temperature=new.temperature, region_probs=new.region_probs)

        learner_state, update_metrics = learner.learn(learner_state, memory,
                                                      proposal.region_ids, learn_key, hp)
        metrics = {
            **episode_metrics(episode),
            "whole": whole.astype(jnp.float32),
            "dropped_episodes": dropped.astype(jnp.float32),
            "goal_to_target": jnp.linalg.norm(new.goals - new.targets, axis=-1).mean(),
            **update_metrics,
        }
        return (learner_state, memory, goal_state, stagger, proposal), metrics

    def run_iteration(learner_state, memory, goal_state, stagger, proposal, iteration, key, hp):
        carry = (learner_state, memory, goal_state, stagger, proposal)
        inputs = (jnp.arange(num_groups), jax.random.split(key, num_groups))
        carry, metrics = jax.lax.scan(lambda c, x: run_period(c, x, hp, iteration), carry,
                                      inputs)
        weights = metrics.pop("whole")
        stored = weights.sum()

        def over_whole(values):  # mean over the whole episodes that ended this iteration
            return jnp.where(weights > 0, values, 0.0).sum() / jnp.maximum(stored, 1.0)

        out = {name: over_whole(metrics.pop(name)) for name in EPISODE_METRICS}
        out["dropped_episodes"] = over_whole(metrics.pop("dropped_episodes"))
        out["goal_to_target"] = metrics.pop("goal_to_target").mean()
        # Update metrics: mean over the periods that ran (NaN while the memory was empty).
        out.update({name: jnp.nanmean(values) for name, values in metrics.items()})
        return (*carry, out)

    return init, run_iteration
