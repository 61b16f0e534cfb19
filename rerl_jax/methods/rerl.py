"""RERL's goal proposer (paper §3, Algorithm 2, lines 2–6), on region memories.

Per iteration: temperature ι (§3.1) → region per env slot (Eq. 5) → goal (Eq. 9–11) and
anti-goal (the visited state of average value, §3.2) → optionally relabel the memories whose
goal changed (§3.3). In the first iteration env e goes to region e mod N with g = g*, ḡ = ḡ*
(Algorithm 2, line 2: every region is seeded before the first selection).

N and Z swept by masking (`hp.rerl.active_regions`, `active_top_z`; 0 = all allocated): only the
first N′ = active_regions of the N allocated regions are used — Eq. 5 gives the others
probability 0, the seeding sends env e to region e mod N′, the 1/N of Eq. 10 is 1/N′ and only
active regions' goals are ĝ_j — and only the first active_top_z of the Z ranks are kept. Every
random draw is shape-independent (`goals.sample_categorical`), so a run with N allocated and N′
active equals a run with N′ allocated (docs/SWEEPS.md). The per-region capacity C is fixed.

Two readings of "each memory binds a specific goal" (`goal_mode`, docs/ALGORITHM.md):
- per_region: one goal per region, computed against the task of env n (n < N) of this
  iteration; all envs drawn into region n share that task and goal;
- per_env: every env gets a goal against its own g*; ĝ_j (Eq. 10) is the mean of the goals
  proposed for region j.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp

from rerl_jax import goals as goal_kernels
from rerl_jax import memory as mem
from rerl_jax.methods.base import GoalState, Method, Proposal

RERL_REWARD = goal_kernels.intrinsic_reward  # Eq. 2
# fold_in data of the target_share draw: far above any category index that the region draws
# fold in (`goals.sample_categorical` uses 0..N-1).
_TARGET_SHARE_STREAM = 2**31 - 1
# `RERLConfig.reward` -> (reward fn, the (min, max) of one step's reward, None = unbounded):
# Eq. 2 as written; Eq. 2 − 1 (HER's offset); the paper's §2 reward without the anti-goal;
# HER's sparse reward.
REWARDS = {
    "eq2": (RERL_REWARD, (None, 1.0)),  # min(0, ·) ≥ −d(g, ḡ): no maze-free lower bound
    "shifted": (goal_kernels.shifted_intrinsic_reward, (None, 0.0)),
    "dense": (goal_kernels.dense_reward, (None, 1.0)),
    "sparse": (goal_kernels.sparse_reward, (-1.0, 0.0)),
}


def configure(method, cfg):
    """The method under `cfg.rerl`: its reward (`REWARDS`); Eq. 2's shaped distance and Eq. 11's
    distance to g* Euclidean, or the path length through the maze."""
    reward, reward_range = REWARDS[cfg.rerl.reward]
    method = dataclasses.replace(method, reward=reward, reward_range=reward_range)
    if "geodesic" in (cfg.rerl.goal_distance, cfg.rerl.reward_distance):
        from rerl_jax.train import make_env  # noqa: PLC0415 (train imports the methods)

        table = make_env(cfg).geodesic_table()
        if table is None:  # no walls: the path is the straight line
            return method
        if cfg.rerl.goal_distance == "geodesic":
            method = dataclasses.replace(
                method, propose=functools.partial(propose, target_distance=table.distance))
        if cfg.rerl.reward_distance == "geodesic":  # eq2, shifted or dense (config.validate)
            method = dataclasses.replace(
                method, reward=functools.partial(method.reward, distance=table.distance))
    return method


def _task_keys(starts, targets):
    """x* = (φ(s_0), g*, ḡ* = φ(s_0)) in the layout of the memory keys (φ(s_0), g, ḡ)."""
    return jnp.concatenate([starts, targets, starts], axis=-1)


def _region_candidates(memory):
    """Per-region goal candidates: the visited states s_1..s_T of every stored trajectory, but
    none past its terminal (a flipped ant's states are no goals)."""
    achieved = memory.achieved[:, :, 1:]  # (N, C, T, G)
    step_valid = memory.valid[:, :, None] & ~memory.done[:, :, 1:]
    return achieved, step_valid


def _candidate_values(ctx, memory, value_fn, scale):
    """V of Eq. 9–11 on the `value_scale` scale: (N, C) V(x_z) of each stored trajectory, or with
    rerl.candidate_value = state (N, C, T) the learner's V(s_0^z, φ(s_t^z), ḡ_z) for each of its
    candidate states s_1..s_T (HGG's per-candidate value), one region at a time."""
    if ctx.cfg.rerl.candidate_value == "trajectory":
        return memory.values[:, :, 0] * scale
    achieved = memory.achieved[:, :, 1:]  # (N, C, T, G)

    def region(inputs):
        start_obs, goals, anti = inputs  # (C, O), (C, T, G), (C, G)
        per_step = lambda x: jnp.broadcast_to(x[:, None], goals.shape[:2] + x.shape[-1:])  # noqa
        return value_fn(per_step(start_obs), goals, per_step(anti))

    values = jax.lax.map(region, (memory.obs[:, :, 0], achieved, memory.anti_goal))
    return values * scale


def target_distances(memory, targets, chunk_size: int = 64, target_distance=None):
    """(B, N): per env and region, the least d(φ(s), g*_e) over the region's visited live states
    s_1..s_T (+inf for an empty region) — `rerl.region_score = target_distance`; d Euclidean
    unless `target_distance` (a `goals.DistanceFn`) is given."""
    achieved, step_valid = _region_candidates(memory)  # (N, C, T, G), (N, C, T)
    to_target = target_distance or goal_kernels.euclidean

    def one(target):
        dist = to_target(achieved, target)
        return jnp.min(jnp.where(step_valid, dist, jnp.inf), axis=(1, 2))

    return jax.lax.map(one, targets, batch_size=min(chunk_size, targets.shape[0]))


def _masked_counts(ctx, memory, hp):
    """(N′ () int32 regions in use, active (N,) bool, Z () int32 ranks in use, static Z)."""
    n_active = goal_kernels.active_count(hp.rerl.active_regions, ctx.num_regions)
    top_z = min(ctx.cfg.top_z, memory.valid.shape[1])
    z_active = goal_kernels.active_count(hp.rerl.active_top_z, top_z)
    return n_active, jnp.arange(ctx.num_regions) < n_active, z_active, top_z


def _per_region_goals(ctx, memory, goal_state, tasks, hp, values, target_distance):
    """One goal per region against the task of env n (n < N): (N, G) goals, targets, starts."""
    n = ctx.num_regions
    n_active, active, z_active, top_z = _masked_counts(ctx, memory, hp)
    targets, starts = tasks.targets[:n], tasks.starts[:n]
    achieved, step_valid = _region_candidates(memory)
    others_valid = (goal_state.region_goal_valid & active)[None, :] & ~jnp.eye(n, dtype=bool)

    def one(achieved_n, step_valid_n, values_n, valid_n, keys_n, task, target, other_valid):
        goal, _, _ = goal_kernels.generate_goal(
            achieved_n, step_valid_n, values_n, valid_n, keys_n, task, target,
            goal_state.region_goals, other_valid,
            alpha=hp.rerl.alpha, beta=hp.rerl.beta, lipschitz=hp.rerl.lipschitz,
            num_regions=n_active, top_z=top_z, active_z=z_active, target_distance=target_distance,
        )
        return goal

    region_goals = jax.vmap(one)(
        achieved, step_valid, values, memory.valid, memory.keys,
        _task_keys(starts, targets), targets, others_valid,
    )
    return region_goals, targets, starts


def _per_env_goals(ctx, memory, goal_state, tasks, region_ids, hp, values, target_distance):
    """A goal per env against its own g* (batched Eq. 9–11): (B, G)."""
    n_active, active, z_active, top_z = _masked_counts(ctx, memory, hp)
    achieved, step_valid = _region_candidates(memory)
    goals, _, _ = goal_kernels.generate_goals_batched(
        achieved, memory.valid, values, memory.keys, region_ids,
        _task_keys(tasks.starts, tasks.targets), tasks.targets,
        goal_state.region_goals, goal_state.region_goal_valid & active,
        alpha=hp.rerl.alpha, beta=hp.rerl.beta, lipschitz=hp.rerl.lipschitz, num_regions=n_active,
        top_z=top_z, active_z=z_active, step_valid=step_valid, target_distance=target_distance,
    )
    return goals


def propose(ctx, memory, goal_state, tasks, key, hp, progress, first, value_fn,
            target_distance=None):
    """Algorithm 2, lines 2–6, for all B envs (module docstring); `target_distance` is Eq. 11's
    distance to g* (`goals.DistanceFn`, bound by `configure`; None = Euclidean)."""
    n = ctx.num_regions
    num_envs = tasks.targets.shape[0]
    scale = goal_kernels.value_scale(hp.gamma, ctx.cfg.value_scale)

    temperature = goal_kernels.temperature_schedule(
        progress, hp.rerl.temperature_start, hp.rerl.temperature_end)
    n_active, active, _, _ = _masked_counts(ctx, memory, hp)
    max_values, region_valid = mem.region_max_values(memory)
    if ctx.cfg.rerl.region_score == "target_distance":  # Eq. 5 per env, on its own g*
        scores = -target_distances(memory, tasks.targets,
                                   target_distance=target_distance)  # (B, N)
        env_probs = jax.vmap(goal_kernels.region_probabilities, in_axes=(0, None, None, None))(
            jnp.where(region_valid, scores, 0.0), region_valid, temperature, active)
        probs = env_probs.mean(axis=0)  # logged: the mean over envs
        drawn = goal_kernels.sample_categorical_rows(key, jnp.log(env_probs))
    else:
        probs = goal_kernels.region_probabilities(max_values * scale, region_valid,
                                                  temperature, active=active)
        # Shape-independent draw: masked regions (p = 0) change no env's region (module
        # docstring).
        drawn = goal_kernels.sample_categorical(key, jnp.log(probs), num_envs)
    region_ids = jnp.where(first, jnp.arange(num_envs, dtype=jnp.int32) % n_active, drawn)

    values = _candidate_values(ctx, memory, value_fn, scale)
    if ctx.cfg.goal_mode == "per_region":
        region_goals, region_targets, region_starts = _per_region_goals(
            ctx, memory, goal_state, tasks, hp, values, target_distance)
        region_anti = mem.region_anti_goals(memory, region_starts)
        # The seeding iteration keeps every env's own task (no region goal exists yet).
        targets = jnp.where(first, tasks.targets, region_targets[region_ids])
        starts = tasks.starts
        goals = region_goals[region_ids]
        anti_goals = region_anti[region_ids]
        new_valid = memory.valid.any(axis=1)
        if ctx.cfg.relabel_on_goal_change:
            # §3.3: new keys, rewards, returns and values under the region's new (g, ḡ), the
            # horizon bootstrapped by the learner's value for the new goal.
            final_obs = memory.obs[:, :, -1]  # (N, C, O)
            per_slot = lambda x: jnp.broadcast_to(  # noqa: E731
                x[:, None], final_obs.shape[:2] + x.shape[-1:])
            bootstrap = value_fn(final_obs, per_slot(region_goals), per_slot(region_anti))
            memory = mem.relabel_regions(
                memory, region_goals, region_anti, new_valid & ~first, gamma=hp.gamma,
                threshold=ctx.threshold, key_resolution=ctx.key_resolution,
                monte_carlo=ctx.cfg.monte_carlo_values, reward_fn=ctx.reward or RERL_REWARD,
                bootstrap=bootstrap, terminal_value=ctx.cfg.terminal_value,
                terminal_penalty=ctx.cfg.terminal_penalty)
    else:
        targets, starts = tasks.targets, tasks.starts
        goals = _per_env_goals(ctx, memory, goal_state, tasks, region_ids, hp, values,
                               target_distance)
        if ctx.cfg.rerl.anti_goal == "start":  # each env's own ḡ* = φ(s_0)
            anti_goals = starts
        else:  # §3.2: the region's visited state of average value, shared by its envs
            anti_goals = mem.region_anti_goals(memory, starts[0])[region_ids]
        # ĝ_j of Eq. 10 for the next iteration: the mean of the goals proposed for region j.
        counts = jnp.zeros(n).at[region_ids].add(1.0)
        sums = jnp.zeros((n, goals.shape[1])).at[region_ids].add(goals)
        region_goals = sums / jnp.maximum(counts, 1.0)[:, None]
        new_valid = counts > 0

    # Before a region holds any trajectory (and in the seeding iteration): g = g*, ḡ = ḡ*.
    has_data = memory.valid.any(axis=1)[region_ids] & ~first
    goals = jnp.where(has_data[:, None], goals, targets)
    anti_goals = jnp.where(has_data[:, None], anti_goals, starts)
    # hp.rerl.target_share: a share of the envs act on their own task (g*, φ(s_0)) instead. Its
    # own random stream, so share 0 leaves every other draw (and the run) unchanged.
    on_task = jax.random.uniform(jax.random.fold_in(key, _TARGET_SHARE_STREAM),
                                 (num_envs,)) < hp.rerl.target_share
    goals = jnp.where(on_task[:, None], tasks.targets, goals)
    anti_goals = jnp.where(on_task[:, None], tasks.starts, anti_goals)
    targets = jnp.where(on_task[:, None], tasks.targets, targets)

    goal_state = GoalState(
        region_goals=jnp.where(first, goal_state.region_goals, region_goals),
        region_goal_valid=jnp.where(first, goal_state.region_goal_valid, new_valid),
    )
    proposal = Proposal(region_ids=region_ids, goals=goals, anti_goals=anti_goals,
                        targets=targets, temperature=temperature, region_probs=probs)
    return proposal, goal_state, memory


RERL = Method(
    name="rerl",
    learner="ddpg",
    propose=propose,
    reward=RERL_REWARD,
    reward_range=REWARDS["eq2"][1],
    uses_regions=True,
    episodic=True,
    description="RERL + DDPG: region memories, Eq. 5 selection, Eq. 9–11 goals, episodic term",
    configure=configure,
    config_section="rerl",
    # With PPO (preset rerl_ppo, paper Fig. 5(f)) the finished episode is inserted into its
    # region as for DDPG; the value network's memory pull is PPOConfig.episodic_values.
    learners=("ddpg", "ppo"),
)
