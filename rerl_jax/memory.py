"""Region memories (§3.1, §3.3): N ring buffers of C trajectories, as fixed-size arrays.

Everything here is a pure function of a `RegionMemory` and arrays; "empty" is a mask. Values are
kept on the return scale (what the critic's episodic term needs); Eq. 5 and 9–11 take them
through `goals.value_scale`. Sizes: N regions, C trajectories per region, T steps, O observation
size, A action size, G goal size, B trajectories per call. Readings: docs/ALGORITHM.md.
"""

import math
import warnings
from typing import get_args

import chex
import jax
import jax.numpy as jnp
from flax import struct

from rerl_jax.config import TerminalValue
from rerl_jax.goals import RewardFn, anti_goal, intrinsic_reward, sample_categorical
from rerl_jax.types import Trajectory, Transition


@struct.dataclass
class RegionMemory:
    """N ring buffers of C trajectories; slot c of region n is one stored episode."""

    obs: jax.Array  # (N, C, T+1, O) s_0 .. s_T
    actions: jax.Array  # (N, C, T, A) a_0 .. a_{T-1}
    achieved: jax.Array  # (N, C, T+1, G) φ(s_0) .. φ(s_T)
    goal: jax.Array  # (N, C, G) g of the key (the episode's, or the relabelled one)
    anti_goal: jax.Array  # (N, C, G) ḡ of the key
    target: jax.Array  # (N, C, G) g*, the task's terminal goal (for plots)
    bootstrap: jax.Array  # (N, C) learner's V(s_T, g, ḡ) at insert: the return past T
    returns: jax.Array  # (N, C, T) R_t: discounted return-to-go of the reward under (g, ḡ)
    values: jax.Array  # (N, C, T) V(x_t), Eq. 12: max R over the region's live steps in x_t's cell
    done: jax.Array  # (N, C, T+1) bool: s_t is past the episode's terminal (latched env done);
    # transition t is live iff ~done[t] (`live_steps`); all False where envs never terminate
    restarted: jax.Array  # (N, C, T) bool: transition t ended in a terminal and the env went on
    # from its restart state (obs[t+1] is that state's; `TrainConfig.restart_on_terminal`).
    # All False without restarts. The first life (the prefix before `done`) is what the
    # region values of Eq. 12 read; with a restart every transition is replayed (`replay_steps`)
    valid: jax.Array  # (N, C) bool: the slot holds a trajectory
    pointer: jax.Array  # (N,) int32: next slot to write (the oldest once the buffer is full)
    count: jax.Array  # (N,) int32: trajectories ever inserted

    @classmethod
    def create(cls, num_regions: int, capacity: int, episode_length: int, obs_size: int,
               action_size: int, goal_size: int, *, num_envs: int | None = None):
        """An empty memory. With `num_envs`, warns when one iteration's trajectories for a region
        (≈ B/N) exceed a tenth of C: the buffer would then hold fewer than ~10 iterations."""
        if num_envs is not None and num_envs / num_regions > capacity / 10:
            warnings.warn(
                f"region memory capacity C={capacity} holds only "
                f"{capacity * num_regions / num_envs:.1f} iterations of history at "
                f"B={num_envs} envs over N={num_regions} regions; use C >= 10*B/N = "
                f"{math.ceil(10 * num_envs / num_regions)}", stacklevel=2)
        n, c, t = num_regions, capacity, episode_length
        zeros = lambda *shape: jnp.zeros(shape, jnp.float32)  # noqa: E731
        return cls(
            obs=zeros(n, c, t + 1, obs_size), actions=zeros(n, c, t, action_size),
            achieved=zeros(n, c, t + 1, goal_size), goal=zeros(n, c, goal_size),
            anti_goal=zeros(n, c, goal_size), target=zeros(n, c, goal_size),
            bootstrap=zeros(n, c), returns=zeros(n, c, t), values=zeros(n, c, t),
            done=jnp.zeros((n, c, t + 1), bool), restarted=jnp.zeros((n, c, t), bool),
            valid=jnp.zeros((n, c), bool), pointer=jnp.zeros(n, jnp.int32),
            count=jnp.zeros(n, jnp.int32))

    @staticmethod
    def size_bytes(num_regions: int, capacity: int, episode_length: int, obs_size: int,
                   action_size: int, goal_size: int) -> int:
        """Bytes a memory of these sizes takes, without allocating it."""
        shapes = jax.eval_shape(lambda: RegionMemory.create(
            num_regions, capacity, episode_length, obs_size, action_size, goal_size))
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))

    @property
    def nbytes(self) -> int:
        return sum(x.nbytes for x in jax.tree.leaves(self))

    @property
    def keys(self) -> jax.Array:
        """(N, C, 3G) the trajectory keys x_z = (φ(s_0), g, ḡ) of Eq. 9–10."""
        return jnp.concatenate([self.achieved[:, :, 0], self.goal, self.anti_goal], axis=-1)

    @property
    def trajectory_values(self) -> jax.Array:
        """(N, C) V(x_z): a trajectory's value is its value at t = 0 (return scale)."""
        return self.values[:, :, 0]


# --------------------------------------------------------------------------------------------
# Returns and the key-cell values of Eq. 12


def discounted_returns(rewards, bootstrap, gamma, terminal=None, terminal_values=None):
    """R_t = r_t + γ R_{t+1}, R_T = bootstrap; on a terminal step R_t = r_t + γ V_fail,t instead.

    rewards (T,), bootstrap (), gamma () -> (T,). terminal (T,) bool and terminal_values (T,)
    (`failure_values`) are optional: without them no step is terminal. Steps after a terminal
    get a return too, but nothing reads it (they are masked as not live).
    """
    chex.assert_rank(rewards, 1)
    if terminal is None:
        terminal = jnp.zeros(rewards.shape, bool)
        terminal_values = jnp.zeros_like(rewards)

    def back(future, step):
        reward, is_terminal, fail_value = step
        ret = reward + gamma * jnp.where(is_terminal, fail_value, future)
        return ret, ret

    _, returns = jax.lax.scan(back, jnp.asarray(bootstrap, jnp.float32),
                              (rewards, terminal, terminal_values), reverse=True)
    return returns


def live_steps(done) -> tuple[jax.Array, jax.Array]:
    """(live, terminal), each (..., T) bool, of a latched done (..., T+1): transition t is live
    iff s_t is not done, terminal iff it is live and s_{t+1} is done (the env's first unhealthy
    state). Live steps are a prefix of the episode."""
    done = jnp.asarray(done) > 0
    live = ~done[..., :-1]
    return live, live & done[..., 1:]


def replay_steps(done, restarted) -> tuple[jax.Array, jax.Array]:
    """(replay_length (...,) int32, terminal (..., T) bool) of stored trajectories, done
    (..., T+1) latched and restarted (..., T): what the learner may sample. Without a restart
    the live prefix and its one terminal (`live_steps`); once an env restarted, all T
    transitions (every life), each life's fall a terminal. Every life ends at a terminal or at
    T − 1 (`life_ends`)."""
    live, terminal = live_steps(done)
    restarted = jnp.asarray(restarted) > 0
    any_restart = jnp.any(restarted, axis=-1)
    length = jnp.where(any_restart, live.shape[-1], jnp.sum(live, axis=-1)).astype(jnp.int32)
    return length, terminal | restarted


def life_ends(t, terminal, replay_length) -> jax.Array:
    """(M,) int32 the last transition of the life that transition t (M,) is in: the first
    terminal at or after t in terminal (M, T), else replay_length (M,) − 1."""
    steps = terminal.shape[-1]
    index = jnp.arange(steps)
    ahead = terminal & (index[None] >= t[:, None])
    first = jnp.min(jnp.where(ahead, index[None], steps), axis=-1)
    return jnp.minimum(first, replay_length - 1).astype(jnp.int32)


TERMINAL_VALUES = get_args(TerminalValue)  # `TrainConfig.terminal_value`


def failure_reward(achieved, goal, anti_goal_, reward_fn: RewardFn,
                   terminal_value: str = "floor", penalty: float = 0.0) -> jax.Array:
    """r_fail: one step's reward forever after a terminal at φ(s_{t+1}) = achieved (G,), never
    a success (reward_fn with δ = −1); goal, anti_goal (G,) -> ().

    'floor' (default): the reward's least value under (g, ḡ), taken at φ = ḡ. For HER's sparse
    reward −1; for Eq. 2 −d(g, ḡ), which no state goes below (−d(φ, g) + d(φ, ḡ) ≥ −d(g, ḡ),
    the triangle inequality; Eq. 2 − 1 likewise). So no terminal is ever worth more than a
    life that fails, and flipping never pays.
    'state': the reward at φ(s_{t+1}), as if the agent stayed where it fell. Under Eq. 2 that
    is the progress made so far, kept forever: a flip then locks in a near-miss, which beats
    the risk of walking away from it (an ant learned to flip: docs/ALGORITHM.md §8a).
    Under HER's sparse reward the two are equal.
    penalty (≥ 0, `TrainConfig.terminal_penalty`, plus PPO's control cost at its most, c·A) is
    taken off r_fail: every step after the fall costs that much more than the rule above. At
    the floor under a sparse reward a fall costs nothing while no goal is reached yet (a life
    that fails is worth the floor too); a penalty makes falling worse than failing upright, as
    brax's healthy reward does.
    """
    if terminal_value not in TERMINAL_VALUES:
        raise ValueError(f"terminal_value={terminal_value!r} unknown; "
                         f"use {' or '.join(TERMINAL_VALUES)}")
    where = anti_goal_ if terminal_value == "floor" else achieved
    return reward_fn(where, goal, anti_goal_, -1.0) - penalty


def failure_values(achieved, goal, anti_goal_, gamma, reward_fn: RewardFn,
                   terminal_value: str = "floor", penalty: float = 0.0) -> jax.Array:
    """V_fail,t = r_fail/(1 − γ) (`failure_reward`): the return past a terminal at s_{t+1}, the
    pessimistic value the method's reward implies. achieved (T+1, G), goal, anti_goal (G,)
    -> (T,)."""
    fail = jax.vmap(failure_reward, in_axes=(0, None, None, None, None, None))(
        achieved[1:], goal, anti_goal_, reward_fn, terminal_value, penalty)
    return fail / (1.0 - gamma)


def _done_or_zeros(trajectories: Trajectory) -> jax.Array:
    if trajectories.done is None:
        return jnp.zeros(trajectories.achieved.shape[:-1], bool)
    return jnp.asarray(trajectories.done) > 0


def _restarted_or_zeros(trajectories: Trajectory) -> jax.Array:
    if trajectories.restarted is None:
        return jnp.zeros(trajectories.actions.shape[:-1], bool)
    return jnp.asarray(trajectories.restarted) > 0


def trajectory_rewards(achieved, goal, anti_goal_, threshold, reward_fn: RewardFn) -> jax.Array:
    """r_t = reward(φ(s_{t+1}) | g, ḡ), t < T: achieved (T+1, G), goal, anti_goal (G,) -> (T,)."""
    return jax.vmap(reward_fn, in_axes=(0, None, None, None))(
        achieved[1:], goal, anti_goal_, threshold)


def cell_max(cells, values, valid) -> jax.Array:
    """Segment max of `values` over rows of equal integer `cells`, ignoring invalid rows.

    cells (P, K) int32, values (P,), valid (P,) bool -> (P,): for each row, the max value of the
    valid rows in its cell (-inf if none). A lexicographic sort groups equal cells exactly (a hash
    could merge two cells); the scatter-max is order-independent, the un-sort a permutation.
    """
    chex.assert_rank([cells, values, valid], [2, 1, 1])
    rows, num_keys = cells.shape
    *sorted_cells, perm = jax.lax.sort(
        (*cells.T, jnp.arange(rows, dtype=jnp.int32)), num_keys=num_keys)
    sorted_cells = jnp.stack(sorted_cells, axis=-1)
    starts = jnp.concatenate(
        [jnp.ones(1, bool), jnp.any(sorted_cells[1:] != sorted_cells[:-1], axis=-1)])
    segment = jnp.cumsum(starts) - 1
    masked = jnp.where(valid, values, -jnp.inf)[perm]
    best = jax.ops.segment_max(masked, segment, num_segments=rows, indices_are_sorted=True)
    return jnp.zeros_like(values).at[perm].set(best[segment])


def _region_values(achieved, goal, anti_goal_, returns, valid, resolution, done) -> jax.Array:
    """Eq. 12 for one region: V(x_t) = max R over the region's stored live steps whose key
    (φ(s_t), g, ḡ) falls in the same cell of the grid of side `resolution`.

    achieved (C, T+1, G), goal, anti_goal (C, G), returns (C, T), valid (C,), done (C, T+1)
    -> (C, T); 0 on invalid slots and on steps after a terminal.
    """
    capacity, steps = returns.shape
    per_step = lambda x: jnp.broadcast_to(x[:, None], (capacity, steps, x.shape[-1]))  # noqa
    keys = jnp.concatenate([achieved[:, :-1], per_step(goal), per_step(anti_goal_)], axis=-1)
    cells = jnp.floor(keys / resolution).astype(jnp.int32).reshape(capacity * steps, -1)
    step_valid = valid[:, None] & live_steps(done)[0]
    values = cell_max(cells, returns.reshape(-1), step_valid.reshape(-1)).reshape(capacity, steps)
    return jnp.where(step_valid, values, 0.0)


def _resolution(threshold, key_resolution):
    return threshold if key_resolution is None else key_resolution


# --------------------------------------------------------------------------------------------
# Writing: seeding, insert, relabel


def seed_regions(num_envs: int, num_regions: int) -> jax.Array:
    """Algorithm 2, line 2: in the first iteration env e goes to region e mod N. (B,) int32."""
    if num_envs < num_regions:
        raise ValueError(
            f"num_envs={num_envs} < num_regions={num_regions}: the first iteration seeds every "
            f"region with one env's trajectory, so num_envs must be >= num_regions")
    return jnp.arange(num_envs, dtype=jnp.int32) % num_regions


def plan_writes(pointer, region_ids, capacity: int):
    """Where `insert` writes: B trajectories, in batch order, to consecutive slots of their
    region's ring buffer from its pointer; of more than C for one region only the last C.

    pointer (N,) int32, region_ids (B,) int in [0, N) -> (row (B,), slot (B,), arrivals (N,)):
    row is the region, or N (out of bounds, dropped) for a trajectory that a later one of the
    same call would overwrite, so the kept (row, slot) pairs are unique.
    """
    num_regions = pointer.shape[0]
    onehot = (region_ids[:, None] == jnp.arange(num_regions)).astype(jnp.int32)  # (B, N)
    # rank[b]: how many earlier trajectories of this call go to b's region.
    rank = jnp.take_along_axis(jnp.cumsum(onehot, 0) - onehot, region_ids[:, None], 1)[:, 0]
    arrivals = jnp.sum(onehot, 0)
    keep = rank >= arrivals[region_ids] - capacity  # the last C of each region
    slot = (pointer[region_ids] + rank) % capacity
    return jnp.where(keep, region_ids, num_regions), slot, arrivals


def insert(memory: RegionMemory, trajectories: Trajectory, region_ids, *, gamma, threshold,
           key_resolution=None, monte_carlo: bool = False,
           reward_fn: RewardFn = intrinsic_reward,
           terminal_value: str = "floor", terminal_penalty: float = 0.0) -> RegionMemory:
    """Write B trajectories into their regions' ring buffers in one call (§3.3, Eq. 12).

    Trajectories of one region take consecutive slots from its write pointer, in batch order;
    the oldest are overwritten when a buffer wraps; if more than C arrive for a region only its
    last C are written. Every written (region, slot) pair is unique, so the result does not
    depend on the order XLA applies duplicate scatter indices in (undefined on GPU).
    Returns are bootstrapped at the horizon by `bootstrap_value` (a time limit is not a
    termination) unless `monte_carlo`; the values of every region are then recomputed (Eq. 12).

    Args: trajectories: a `Trajectory` with a leading axis B. region_ids: (B,) int in [0, N).
      gamma, threshold (δ): () may be traced. key_resolution: cell side (default δ).
      reward_fn: static, e.g. `goals.sparse_reward` for the HER baseline.
      terminal_value, terminal_penalty: static, V_fail past a terminal (`failure_reward`).
    """
    num_regions, capacity = memory.valid.shape
    num_new = region_ids.shape[0]
    chex.assert_shape(trajectories.achieved, (num_new, *memory.achieved.shape[2:]))
    chex.assert_shape(trajectories.obs, (num_new, *memory.obs.shape[2:]))
    rewards = jax.vmap(trajectory_rewards, in_axes=(0, 0, 0, None, None))(
        trajectories.achieved, trajectories.goal, trajectories.anti_goal, threshold, reward_fn)
    bootstrap = trajectories.bootstrap_value
    if monte_carlo:  # plain Monte-Carlo: nothing past the horizon
        bootstrap = jnp.zeros_like(bootstrap)
    done = _done_or_zeros(trajectories)
    returns = _terminated_returns(trajectories.achieved, trajectories.goal,
                                  trajectories.anti_goal, rewards, bootstrap, done, gamma,
                                  reward_fn, terminal_value, terminal_penalty)

    row, slot, arrivals = plan_writes(memory.pointer, region_ids, capacity)

    def put(buffer, new):
        return buffer.at[row, slot].set(new.astype(buffer.dtype), mode="drop")

    memory = memory.replace(
        obs=put(memory.obs, trajectories.obs), actions=put(memory.actions, trajectories.actions),
        achieved=put(memory.achieved, trajectories.achieved),
        goal=put(memory.goal, trajectories.goal),
        anti_goal=put(memory.anti_goal, trajectories.anti_goal),
        target=put(memory.target, trajectories.target),
        bootstrap=put(memory.bootstrap, trajectories.bootstrap_value),
        returns=put(memory.returns, returns), done=put(memory.done, done),
        restarted=put(memory.restarted, _restarted_or_zeros(trajectories)),
        valid=put(memory.valid, jnp.ones(num_new, bool)),
        pointer=(memory.pointer + arrivals) % capacity, count=memory.count + arrivals)
    values = jax.vmap(_region_values, in_axes=(0, 0, 0, 0, 0, None, 0))(
        memory.achieved, memory.goal, memory.anti_goal, memory.returns, memory.valid,
        _resolution(threshold, key_resolution), memory.done)
    return memory.replace(values=values)


def _terminated_returns(achieved, goals, anti_goals, rewards, bootstrap, done, gamma, reward_fn,
                        terminal_value, terminal_penalty):
    """Returns (B, T) of B trajectories, each cut at its terminal with V_fail (Eq. 12 input)."""
    _, terminal = live_steps(done)
    fail = jax.vmap(failure_values, in_axes=(0, 0, 0, None, None, None, None))(
        achieved, goals, anti_goals, gamma, reward_fn, terminal_value, terminal_penalty)
    return jax.vmap(discounted_returns, in_axes=(0, 0, None, 0, 0))(
        rewards, bootstrap, gamma, terminal, fail)


def _relabel_region(achieved, bootstrap, valid, done, goal, anti_goal_, *, gamma, threshold,
                    resolution, monte_carlo, reward_fn, terminal_value, terminal_penalty):
    """New key (φ(s_0), g′, ḡ′) for every trajectory of one region; rewards (Eq. 2), returns
    and values (Eq. 12) recomputed. Returns (goal (C, G), anti_goal (C, G), returns, values)."""
    capacity = valid.shape[0]
    goals = jnp.broadcast_to(goal, (capacity, goal.shape[-1]))
    anti_goals = jnp.broadcast_to(anti_goal_, (capacity, anti_goal_.shape[-1]))
    rewards = jax.vmap(trajectory_rewards, in_axes=(0, 0, 0, None, None))(
        achieved, goals, anti_goals, threshold, reward_fn)
    if monte_carlo:
        bootstrap = jnp.zeros_like(bootstrap)
    returns = _terminated_returns(achieved, goals, anti_goals, rewards, bootstrap, done, gamma,
                                  reward_fn, terminal_value, terminal_penalty)
    returns = jnp.where(valid[:, None], returns, 0.0)
    values = _region_values(achieved, goals, anti_goals, returns, valid, resolution, done)
    return goals, anti_goals, returns, values


def relabel(memory: RegionMemory, region, goal, anti_goal_, *, gamma, threshold,
            key_resolution=None, monte_carlo: bool = False,
            reward_fn: RewardFn = intrinsic_reward, bootstrap=None,
            terminal_value: str = "floor", terminal_penalty: float = 0.0) -> RegionMemory:
    """§3.3: region `region` (() int, may be traced) now has goal g′ (G,) and anti-goal ḡ′ (G,):
    new keys, rewards and returns recomputed, values recomputed (Eq. 12).

    bootstrap: optional (C,) learner's V(s_T, g′, ḡ′); by default the stored V(s_T, g, ḡ) of
    the old goal is kept (stale; the trainer can pass a fresh one).
    """
    num_regions, _, goal_size = memory.goal.shape
    per_region = lambda x: jnp.broadcast_to(x, (num_regions, goal_size))  # noqa: E731
    if bootstrap is not None:
        bootstrap = jnp.where((jnp.arange(num_regions) == region)[:, None], bootstrap,
                              memory.bootstrap)
    return relabel_regions(
        memory, per_region(goal), per_region(anti_goal_), jnp.arange(num_regions) == region,
        gamma=gamma, threshold=threshold, key_resolution=key_resolution,
        monte_carlo=monte_carlo, reward_fn=reward_fn, bootstrap=bootstrap,
        terminal_value=terminal_value, terminal_penalty=terminal_penalty)


def relabel_regions(memory: RegionMemory, goals, anti_goals, mask, *, gamma, threshold,
                    key_resolution=None, monte_carlo: bool = False,
                    reward_fn: RewardFn = intrinsic_reward, bootstrap=None,
                    terminal_value: str = "floor", terminal_penalty: float = 0.0) -> RegionMemory:
    """`relabel` of every region n with mask[n]: goals, anti_goals (N, G), mask (N,) bool,
    bootstrap optional (N, C). Regions with mask False are left as they are."""
    chex.assert_shape([goals, anti_goals], (memory.goal.shape[0], memory.goal.shape[-1]))
    new_bootstrap = memory.bootstrap if bootstrap is None else bootstrap
    relabelled = jax.vmap(lambda *a: _relabel_region(
        *a, gamma=gamma, threshold=threshold, resolution=_resolution(threshold, key_resolution),
        monte_carlo=monte_carlo, reward_fn=reward_fn, terminal_value=terminal_value,
        terminal_penalty=terminal_penalty))(
        memory.achieved, new_bootstrap, memory.valid, memory.done, goals, anti_goals)
    pick = lambda new, old: jnp.where(mask.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)  # noqa
    goal, anti, returns, values = relabelled
    return memory.replace(
        goal=pick(goal, memory.goal), anti_goal=pick(anti, memory.anti_goal),
        returns=pick(returns, memory.returns), values=pick(values, memory.values),
        bootstrap=pick(new_bootstrap, memory.bootstrap))


# --------------------------------------------------------------------------------------------
# Reading: region values, anti-goals, learner samples


def region_max_values(memory: RegionMemory, *, over: str = "all"):
    """Eq. 5's max_{m ∈ M_n} V_m on the return scale (scale with `goals.value_scale`).

    over='all': the max over every stored step's value (the memory's entries are per step);
    'start': over the trajectories' V(x_z) (t = 0) only.
    Returns: (max_values (N,), valid (N,) bool); max_values is 0 for an empty region.
    """
    if over == "all":  # live steps only: after a terminal there is no value
        live, _ = live_steps(memory.done)
        per_traj = jnp.max(jnp.where(live, memory.values, -jnp.inf), axis=-1)
    elif over == "start":
        per_traj = memory.trajectory_values
    else:
        raise ValueError(f"region_max_values over={over!r} unknown; use 'all' or 'start'")
    valid = jnp.any(memory.valid, axis=-1)
    best = jnp.max(jnp.where(memory.valid, per_traj, -jnp.inf), axis=-1)
    return jnp.where(valid, best, 0.0), valid


def region_anti_goals(memory: RegionMemory, fallback) -> jax.Array:
    """§3.2 anti-goal of every region: the stored state s_t (t < T, the states with a value)
    whose value is nearest the region's mean value. fallback (N, G) or (G,) for empty regions
    (ḡ* = φ(s_0)). Returns (N, G)."""
    num_regions, _, steps = memory.values.shape
    fallback = jnp.broadcast_to(fallback, (num_regions, memory.goal.shape[-1]))
    step_valid = memory.valid[..., None] & live_steps(memory.done)[0]
    return jax.vmap(lambda a, v, m, f: anti_goal(a, v, m, fallback=f))(
        memory.achieved[:, :, :steps], memory.values, step_valid, fallback)


def replay_weights(memory: RegionMemory, region_ids, mode: str = "used") -> jax.Array:
    """(N,) float32 region weights for `sample`'s minibatches (`TrainConfig.replay_regions`).

    used (Algorithm 2, line 13: "sample a minibatch from M_n"): region n ∝ the envs region_ids
    (B,) sent to it this iteration, so a region that takes most envs takes most samples from
    its own C trajectories. stored: region n ∝ its replayable stored transitions
    (`replay_steps`), so every stored transition of the N·C buffer is equally likely (HER's
    uniform replay over the same data).
    """
    num_regions = memory.valid.shape[0]
    if mode == "used":
        return jnp.zeros(num_regions, jnp.float32).at[region_ids].add(1.0)
    if mode == "stored":
        replay = jnp.where(memory.valid, replay_steps(memory.done, memory.restarted)[0], 0)
        return jnp.sum(replay, axis=-1).astype(jnp.float32)
    raise ValueError(f"replay weights mode {mode!r} unknown; use 'used' or 'stored'")


class ReplayIndex(struct.PyTreeNode):
    """What `sample` reads of the whole memory, the same for every minibatch until the next
    insert: computed once per update phase (`replay_index`), not once per gradient step.

    replay_length (N, C) int32 and terminal (N, C, T) bool as `replay_steps` (0 for invalid
    slots); ends (N·C,) int32 the running count of replayable transitions in slot order;
    region_starts, region_ends (N,) int32 each region's share of it."""

    replay_length: jax.Array
    terminal: jax.Array
    ends: jax.Array
    region_starts: jax.Array
    region_ends: jax.Array


def replay_index(memory: RegionMemory) -> ReplayIndex:
    """The replay index of `memory` (see `ReplayIndex`): O(N·C·T), once per update phase."""
    num_regions, capacity, _ = memory.values.shape
    replay_length, terminal = replay_steps(memory.done, memory.restarted)
    replay_length = jnp.where(memory.valid, replay_length, 0)
    ends = jnp.cumsum(replay_length.ravel())  # (N·C,) running count, int32
    region_ends = ends.reshape(num_regions, capacity)[:, -1]
    return ReplayIndex(replay_length=replay_length, terminal=terminal, ends=ends,
                       region_starts=region_ends - jnp.sum(replay_length, axis=-1),
                       region_ends=region_ends)


def sample(memory: RegionMemory, key, batch_size: int, region_weights, her_prob, *, threshold,
           reward_fn: RewardFn = intrinsic_reward, relabelled_value: str = "mask",
           gamma=None, n_step: int = 1, terminal_value: str = "floor",
           terminal_penalty: float = 0.0, index: ReplayIndex | None = None) -> Transition:
    """A learner minibatch from the valid trajectories of the regions picked by `region_weights`.

    Region n is drawn ∝ region_weights[n] among non-empty regions (uniform over them if the
    weights give them no mass; `goals.sample_categorical`, so empty regions appended to the
    memory change no draw), then a valid slot ∝ its replayable steps T_r (`replay_steps`: T
    unless the episode terminated without a restart, then its live prefix), then t uniformly in
    [0, T_r) — every replayable transition of the region equally likely. t's life ends at
    transition k = `life_ends` (k = T_r − 1 without restarts).
    HER "future": with probability her_prob the goal becomes φ(s_{t'}), t' uniform in
    [t+1, k+1] of the same life; the anti-goal stays the stored one; the reward is
    recomputed by the static `reward_fn`. A terminal transition (into the first done state)
    has discount 0 and reward r_t + γ·V_fail (`failure_values` under the static
    `terminal_value` and `terminal_penalty`; pass gamma whenever the memory may hold
    terminated episodes). The episodic value is the stored V(x_t), exact for the stored goal;
    for relabelled goals relabelled_value='mask' sets episodic_mask 0, and 'recompute' gives
    the trajectory's own Monte-Carlo return under g′ (needs gamma). Past the first life (after
    a restart) there is no stored value: episodic_mask 0 unless recomputed.
    The memory must hold at least one valid trajectory.

    n_step > 1 (static; needs gamma): n-step returns. The transition spans the m = min(n,
    k + 1 − t) steps from t (within its life): reward Σ_{j<m} γ^j r_{t+j} under the
    (relabelled) goal, next_obs s_{t+m}, discount γ^{m−1}·(1 − terminal_{t+m−1}), so the
    learner's r + γ·discount·Q(s′) bootstraps with γ^m (and not at all past a terminal, whose
    V_fail is in r_{t+m−1}).

    Args: key: PRNG key. batch_size: static. region_weights: (N,) ≥ 0. her_prob: ().
      index: `replay_index(memory)`, computed here when None (pass it when sampling many
        minibatches from one memory: it reads the whole memory).
    Returns: a `Transition` with leading axis batch_size.
    """
    if n_step < 1 or (n_step > 1 and gamma is None):
        raise ValueError(f"n_step={n_step!r} must be an integer >= 1, and n_step > 1 needs gamma")
    if relabelled_value not in ("mask", "recompute"):
        raise ValueError(f"relabelled_value={relabelled_value!r} unknown; "
                         f"use 'mask' or 'recompute'")
    if relabelled_value == "recompute" and gamma is None:
        raise ValueError("relabelled_value='recompute' needs gamma")
    _, capacity, _ = memory.values.shape
    k_region, k_slot, k_her, k_future = jax.random.split(key, 4)
    filled = jnp.any(memory.valid, axis=-1)
    weights = jnp.where(filled, jnp.maximum(region_weights, 0.0), 0.0)
    weights = jnp.where(jnp.sum(weights) > 0, weights, filled.astype(jnp.float32))
    # Shape-independent draw: appending empty (masked) regions leaves the draws unchanged.
    n = sample_categorical(k_region, jnp.log(weights), batch_size)
    # Within region n every stored live transition is equally likely: an integer u uniform in
    # [0, L_n), L_n the region's live transitions, indexes them in slot order, slot c's T_live
    # steps (a prefix of the episode) after those of the slots before it. One searchsorted of the
    # batch in the flat running count finds the slot, O(batch·log(N·C)) a minibatch (the count is
    # `replay_index`'s, O(N·C·T) once per update phase);
    # a categorical over the C slots per sample costs batch·C (2.6 M draws a gradient step at
    # C = 10⁴). Regions after n do not move its offsets: appended empty regions change no draw.
    # `scan_unrolled`: the default method is a loop of log2(N·C) steps, and a loop nested in
    # the gradient-step scan runs as that many rounds of kernel launches per step on a GPU.
    index = replay_index(memory) if index is None else index
    u = index.region_starts[n] + jax.random.randint(
        k_slot, (batch_size,), 0, index.region_ends[n] - index.region_starts[n])
    flat = jnp.searchsorted(index.ends, u, side="right", method="scan_unrolled")
    flat = flat.astype(jnp.int32)
    c = flat % capacity
    replay_length = index.replay_length[n, c]
    t = u - (index.ends[flat] - replay_length)  # uniform in [0, T_r) of slot c
    terminal = index.terminal[n, c]  # (batch, T) every life's terminal
    life_end = life_ends(t, terminal, replay_length)  # ≥ t: s_0 is never done
    relabelled = jax.random.uniform(k_her, (batch_size,)) < her_prob
    future = jax.random.randint(k_future, (batch_size,), t + 1, life_end + 2)

    goal = jnp.where(relabelled[:, None], memory.achieved[n, c, future], memory.goal[n, c])
    anti = memory.anti_goal[n, c]
    next_achieved = memory.achieved[n, c, t + 1]
    reward = jax.vmap(reward_fn, in_axes=(0, 0, 0, None))(next_achieved, goal, anti, threshold)
    is_terminal = jnp.take_along_axis(terminal, t[:, None], 1)[:, 0]
    if gamma is not None:
        fail = jax.vmap(failure_reward, in_axes=(0, 0, 0, None, None, None))(
            next_achieved, goal, anti, reward_fn, terminal_value, terminal_penalty)
        reward = jnp.where(is_terminal, reward + gamma * fail / (1.0 - gamma), reward)
    value = memory.values[n, c, t]
    if relabelled_value == "recompute":
        rewards = jax.vmap(trajectory_rewards, in_axes=(0, 0, 0, None, None))(
            memory.achieved[n, c], goal, anti, threshold, reward_fn)  # (batch, T)
        fail = jax.vmap(failure_values, in_axes=(0, 0, 0, None, None, None, None))(
            memory.achieved[n, c], goal, anti, gamma, reward_fn, terminal_value,
            terminal_penalty)
        returns = jax.vmap(discounted_returns, in_axes=(0, None, None, 0, 0))(
            rewards, 0.0, gamma, terminal, fail)
        value = jnp.where(relabelled, jnp.take_along_axis(returns, t[:, None], 1)[:, 0], value)
    # Eq. 12's values are the first life's: none past it (after a restart) for the stored goal.
    first_life = ~memory.done[n, c, t]
    if relabelled_value == "recompute":
        value_mask = jnp.where(relabelled | first_life, 1.0, 0.0)
    else:
        value_mask = jnp.where(relabelled | ~first_life, 0.0, 1.0)
    next_obs = memory.obs[n, c, t + 1]
    discount = 1.0 - is_terminal.astype(jnp.float32)
    if n_step > 1:
        reward, next_obs, discount = _n_step(memory, n, c, t, life_end, terminal, goal, anti,
                                             threshold, reward_fn, gamma, n_step,
                                             terminal_value, terminal_penalty)
    return Transition(
        obs=memory.obs[n, c, t], action=memory.actions[n, c, t], reward=reward,
        next_obs=next_obs, discount=discount, goal=goal, anti_goal=anti,
        episodic_value=value, episodic_mask=value_mask, relabelled=relabelled)


def _n_step(memory, n, c, t, life_end, terminal, goal, anti, threshold, reward_fn, gamma,
            n_step: int, terminal_value: str, terminal_penalty: float):
    """(reward, next_obs, discount) of `sample`'s n-step transitions; shapes (M,), (M, O), (M,)."""
    steps = memory.values.shape[2]
    offsets = jnp.arange(n_step)
    span = jnp.minimum(n_step, life_end + 1 - t)  # m ≥ 1 steps before the end of t's life
    index = jnp.minimum(t[:, None] + offsets, steps - 1)  # (M, n) t .. t+n−1, clipped
    used = offsets[None] < span[:, None]
    achieved = memory.achieved[n[:, None], c[:, None], index + 1]  # (M, n, G) φ(s_{t+k+1})
    per_step = jax.vmap(jax.vmap(reward_fn, in_axes=(0, None, None, None)),
                        in_axes=(0, 0, 0, None))
    rewards = per_step(achieved, goal, anti, threshold)
    is_terminal = jnp.take_along_axis(terminal, index, 1) & used
    fail = jax.vmap(jax.vmap(failure_reward, in_axes=(0, None, None, None, None, None)),
                    in_axes=(0, 0, 0, None, None, None))(achieved, goal, anti, reward_fn,
                                                         terminal_value, terminal_penalty)
    fail = fail / (1.0 - gamma)
    rewards = jnp.where(is_terminal, rewards + gamma * fail, rewards)
    powers = gamma ** offsets.astype(jnp.float32)
    reward = jnp.sum(jnp.where(used, rewards * powers, 0.0), axis=-1)
    ends_terminal = jnp.any(is_terminal, axis=-1)
    discount = gamma ** (span - 1).astype(jnp.float32) * (1.0 - ends_terminal.astype(jnp.float32))
    return reward, memory.obs[n, c, t + span], discount
