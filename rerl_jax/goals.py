"""Goal-side kernels of RERL: rewards (Eq. 2), region selection (Eq. 5), goals (Eq. 9–11).

Every kernel is written for one example (one step, one region, one env) in float32 and vmapped
by its caller; `generate_goals_batched` is the exception, a batched entry point for the training
loop that gives exactly `vmap(generate_goal)` without copying the memory once per env.

Sizes: C trajectories per region, S states per trajectory (T or T+1), G goal size, D key size
(D = 3G for keys x = (φ(s0), g, ḡ)), M other-region goals, N regions, B envs.
The readings of the paper taken here are stated, with their switches, in docs/ALGORITHM.md.
"""

import functools
from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp

RewardFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
"""(achieved (G,), goal (G,), anti_goal (G,), threshold ()) -> reward ()."""
DistanceFn = Callable[[jax.Array, jax.Array], jax.Array]
"""(a (..., G), b (..., G), broadcast against each other) -> (...) distance of Eq. 11's
‖φ(s_t) − g*‖ term: the Euclidean `euclidean`, or a maze's path length (`envs.geodesic`)."""


def euclidean(a: jax.Array, b: jax.Array) -> jax.Array:
    """Euclidean distance over the last axis (broadcasting). One definition for every kernel, so
    that the batched and the per-env goal generators compute bit-identical costs."""
    return jnp.sqrt(jnp.sum(jnp.square(a - b), axis=-1))


# --------------------------------------------------------------------------------------------
# Rewards (Eq. 2)


def intrinsic_reward(achieved, goal, anti_goal, threshold,
                     distance: DistanceFn = euclidean) -> jax.Array:
    """Eq. 2: 1 if ‖φ(s_{t+1}) − g‖ ≤ δ, else min(0, −d(φ(s_{t+1}), g) + d(φ(s_{t+1}), ḡ)).

    Args: achieved (G,) φ(s_{t+1}); goal (G,) g; anti_goal (G,) ḡ; threshold () δ;
    distance: d of the shaped term, Euclidean (the paper) or a maze's path length
    (`rerl.reward_distance = geodesic`, bound with functools.partial). Success is always the
    Euclidean δ-ball, the env's own test.
    Returns: () float32.
    """
    chex.assert_rank([achieved, goal, anti_goal], 1)
    reached = euclidean(achieved, goal) <= threshold
    shaped = jnp.minimum(0.0, -distance(achieved, goal) + distance(achieved, anti_goal))
    return jnp.where(reached, 1.0, shaped).astype(jnp.float32)


def shifted_intrinsic_reward(achieved, goal, anti_goal, threshold,
                             distance: DistanceFn = euclidean) -> jax.Array:
    """Eq. 2 − 1 (`RERLConfig.reward = 'shifted'`): 0 within δ of g, else
    min(0, −d(φ(s_{t+1}), g) + d(φ(s_{t+1}), ḡ)) − 1 ≤ −1 — HER's offset (success 0, a step
    elsewhere ≤ −1), the same ordering of returns as Eq. 2 at a fixed horizon."""
    return intrinsic_reward(achieved, goal, anti_goal, threshold, distance) - 1.0


def dense_reward(achieved, goal, anti_goal, threshold,
                 distance: DistanceFn = euclidean) -> jax.Array:
    """The paper's reward before Eq. 2 (§2, `RERLConfig.reward = 'dense'`): 1 if
    ‖φ(s_{t+1}) − g‖ ≤ δ, else −d(φ(s_{t+1}), g); ḡ is ignored. Eq. 2 without its anti-goal
    term and clamp: it tells near-misses of a far goal apart everywhere, where Eq. 2's
    min(0, ·) is 0 on the whole side of the maze nearer g than ḡ.

    Same signature as `intrinsic_reward`. Returns: () float32.
    """
    del anti_goal
    chex.assert_rank([achieved, goal], 1)
    reached = euclidean(achieved, goal) <= threshold
    return jnp.where(reached, 1.0, -distance(achieved, goal)).astype(jnp.float32)


def sparse_reward(achieved, goal, anti_goal, threshold) -> jax.Array:
    """The HER baseline's reward: 0 within δ of g, −1 otherwise; ḡ is ignored.

    Same signature as `intrinsic_reward`, so either can be the memory's static `reward_fn`.
    """
    del anti_goal
    chex.assert_rank([achieved, goal], 1)
    return jnp.where(euclidean(achieved, goal) <= threshold, 0.0, -1.0).astype(jnp.float32)


# --------------------------------------------------------------------------------------------
# Value scale and region selection (Eq. 5)


def value_scale(gamma, mode: str = "per_step") -> jax.Array:
    """Factor that puts memory values (return scale, up to 1/(1−γ)) on the scale of Eq. 5, 9–11.

    'per_step' (default): × (1 − γ), a per-step average reward, commensurate with distances
    (rewards of Eq. 2 are distances), so that V/L in Eq. 9–11 weighs like a distance and
    ι ∈ [0.01, 1] in Eq. 5 spans soft to hard selection. 'return': × 1, the raw return.
    """
    if mode == "per_step":
        return 1.0 - jnp.asarray(gamma, jnp.float32)
    if mode == "return":
        return jnp.float32(1.0)
    raise ValueError(f"value scale mode {mode!r} unknown; use 'per_step' or 'return'")


def temperature_schedule(progress, start=1.0, end=0.01) -> jax.Array:
    """ι(progress) = start · (end / start)^progress, progress ∈ [0, 1] clipped (paper §3.1).

    Geometric: log ι falls linearly, so each tenfold sharpening of the softmax of Eq. 5 takes
    the same share of training (a linear ramp would sit near ι ≈ start for most of it).
    """
    p = jnp.clip(jnp.asarray(progress, jnp.float32), 0.0, 1.0)
    start = jnp.asarray(start, jnp.float32)
    return start * (jnp.asarray(end, jnp.float32) / start) ** p


def region_probabilities(max_values, valid, temperature, active=None) -> jax.Array:
    """Eq. 5: p_n ∝ exp(max_m V_m / ι) over the valid (non-empty) active regions.

    Args: max_values (N,) max value per region, on the scale of `value_scale`; valid (N,) bool;
      temperature () ι > 0; active: optional (N,) bool, the regions in use when N is swept by
      masking (`active_count`): inactive regions get probability exactly 0.
    Returns: (N,) probabilities: exactly 0 for invalid or inactive regions; uniform over the
      active regions if none is valid. Stable at small ι (the largest logit is subtracted).
    """
    chex.assert_rank([max_values, valid], 1)
    chex.assert_equal_shape([max_values, valid])
    if active is None:
        active = jnp.ones(max_values.shape, bool)
    valid = valid & active
    any_valid = jnp.any(valid)
    logits = jnp.where(valid, jnp.where(valid, max_values, 0.0) / temperature, -jnp.inf)
    top = jnp.where(any_valid, jnp.max(logits), 0.0)
    weights = jnp.where(valid, jnp.exp(logits - top), 0.0)
    probs = weights / jnp.where(any_valid, jnp.sum(weights), 1.0)
    uniform = active / jnp.sum(active).astype(jnp.float32)
    return jnp.where(any_valid, probs, uniform).astype(jnp.float32)


def active_count(requested, allocated: int) -> jax.Array:
    """How many of `allocated` regions (or top-Z ranks) are in use: `requested` (() int, may be
    traced: `HParams.rerl.active_regions` / `active_top_z`), 0 meaning all. Returns () int32."""
    requested = jnp.asarray(requested, jnp.int32)
    return jnp.where(requested > 0, jnp.minimum(requested, allocated), allocated).astype(jnp.int32)


def sample_categorical(key, logits, num: int) -> jax.Array:
    """`num` draws of a category n with probability ∝ exp(logits[n]): (N,) -> (num,) int32.

    Gumbel-max, with category n's noise drawn from `fold_in(key, n)`, so a draw does not depend
    on how many categories follow: appending categories of logit −inf (regions masked off when
    N is swept, `active_count`) leaves every draw unchanged. That is what makes a run with N
    allocated and N′ active draw exactly the regions of a run with N′ allocated;
    `jax.random.choice` / `categorical` draw noise of shape (num, N), which changes with N.
    At least one logit must be finite.
    """
    chex.assert_rank(logits, 1)
    noise = jax.vmap(lambda n: jax.random.gumbel(jax.random.fold_in(key, n), (num,)))(
        jnp.arange(logits.shape[0]))  # (N, num)
    return jnp.argmax(logits[:, None] + noise, axis=0).astype(jnp.int32)


def sample_categorical_rows(key, logits) -> jax.Array:
    """One draw per row of `logits` (B, N) -> (B,) int32, row b with probability
    ∝ exp(logits[b]). The noise is `sample_categorical`'s (category n's from `fold_in(key, n)`),
    so B equal rows draw exactly what `sample_categorical(key, row, B)` draws, and appended
    categories of logit −inf change no draw. Each row needs a finite logit."""
    chex.assert_rank(logits, 2)
    num, categories = logits.shape
    noise = jax.vmap(lambda n: jax.random.gumbel(jax.random.fold_in(key, n), (num,)))(
        jnp.arange(categories))  # (N, B)
    return jnp.argmax(logits.T + noise, axis=0).astype(jnp.int32)


# --------------------------------------------------------------------------------------------
# Goal generation (Eq. 9–11)


def _region_cost(achieved, step_valid, traj_values, traj_valid, other_goals, other_valid,
                 beta, lipschitz, num_regions) -> jax.Array:
    """The g*-free part of c[z, t] (Eq. 10–11): −V/L − (1/β)(1/N) Σ_j ‖φ(s_t) − ĝ_j‖.

    Shapes: achieved (C, S, G), step_valid (C, S), traj_values (C,) V(x_z) per trajectory or
    (C, S) V per candidate state (`RERLConfig.candidate_value`), traj_valid (C,),
    other_goals (M, G), other_valid (M,). Returns (C, S), +inf on invalid steps so that they
    never win a min.
    """
    spread = euclidean(achieved[..., None, :], other_goals)  # (C, S, M)
    spread = jnp.sum(jnp.where(other_valid, spread, 0.0), axis=-1) / num_regions
    values = traj_values if traj_values.ndim == 2 else traj_values[:, None]
    # 1/β = 0 at β = inf switches diversity off (spread is finite, so 0 · spread = 0).
    cost = -(values / lipschitz) - (1.0 / beta) * spread
    return jnp.where(step_valid & traj_valid[:, None], cost, jnp.inf)


def _pick_trajectory(min_cost, task_dist, alpha, top_z: int, active_z):
    """Eq. 9–10 ranking: keep the Z trajectories of smallest w = α·d(x_z, x*) + min_t c, then
    the one whose best state has the smallest c (that state is the argmin of Eq. 11 over the
    kept trajectories' states).

    Shapes: min_cost (C,) (+inf if the trajectory has no valid step), task_dist (C,).
    Returns: (z (), found () bool).
    """
    w = alpha * task_dist + min_cost
    k = min(top_z, w.shape[0])
    neg_w, kept_index = jax.lax.top_k(-w, k)  # ties: lower index first
    kept = jnp.isfinite(neg_w)
    if active_z is not None:  # sweeping Z by masking: keep only the first active_z ranks
        kept = kept & (jnp.arange(k) < active_z)
    best = jnp.argmin(jnp.where(kept, min_cost[kept_index], jnp.inf))
    return kept_index[best], jnp.any(kept)


def generate_goal(achieved, step_valid, traj_values, traj_valid, traj_tasks, target_task,
                  target_goal, other_goals, other_valid, *, alpha, beta, lipschitz,
                  num_regions, top_z: int, active_z=None, target_distance: DistanceFn = None):
    """Eq. 9–11 for one region and one task x* = (φ(s0), g*, ḡ*).

    c[z, t] = ‖φ(s^z_t) − g*‖ − V(x_z)/L − (1/β)(1/N) Σ_{j valid} ‖φ(s^z_t) − ĝ_j‖
    w[z]    = α·‖x_z − x*‖ + min_{valid t} c[z, t]                                   (Eq. 10)
    keep the top_z valid trajectories of smallest w (fewer if fewer are valid, only the first
    active_z if given); the goal is φ(s^z_t) at the smallest c over their valid steps (Eq. 11).

    Args:
      achieved: (C, S, G) φ(s_t) of the region's trajectories.
      step_valid: (C, S) bool. traj_values: (C,) V(x_z), or (C, S) V per candidate state, on
        the `value_scale` scale.
      traj_valid: (C,) bool. traj_tasks: (C, D) the keys x_z. target_task: (D,) x*.
      target_goal: (G,) g*. other_goals: (M, G) ĝ_j; other_valid: (M,) bool (mask the region's
        own goal out when passing all N).
      alpha, beta, lipschitz, num_regions: () scalars, may be traced; β = inf: no diversity.
      top_z: static Z. active_z: optional traced count ≤ top_z.
      target_distance: static, the distance of the ‖φ(s_t) − g*‖ term (`DistanceFn`; default
        Euclidean). The diversity and task-key distances stay Euclidean.
    Returns:
      goal (G,), traj_index () int32, step_index () int32 — g* and −1, −1 if no trajectory
      of the region has a valid step.
    """
    to_target = target_distance or euclidean
    chex.assert_rank([achieved, step_valid, traj_valid, traj_tasks], [3, 2, 1, 2])
    chex.assert_rank(traj_values, {1, 2})
    chex.assert_rank([target_task, target_goal, other_goals, other_valid], [1, 1, 2, 1])
    chex.assert_equal_shape_prefix([achieved, step_valid], 2)
    if traj_values.ndim == 2:
        chex.assert_equal_shape([traj_values, step_valid])
    chex.assert_equal_shape_prefix([achieved, traj_values, traj_valid, traj_tasks], 1)
    cost = to_target(achieved, target_goal) + _region_cost(
        achieved, step_valid, traj_values, traj_valid, other_goals, other_valid,
        beta, lipschitz, num_regions)  # (C, S)
    z, found = _pick_trajectory(jnp.min(cost, axis=-1), euclidean(traj_tasks, target_task),
                                alpha, top_z, active_z)
    t = jnp.argmin(cost[z])
    goal = jnp.where(found, achieved[z, t], target_goal)
    return goal, jnp.where(found, z, -1).astype(jnp.int32), jnp.where(found, t, -1).astype(
        jnp.int32)


def generate_goals_batched(achieved, traj_valid, traj_values, traj_tasks, region_ids,
                           target_tasks, target_goals, region_goals, region_goal_valid, *,
                           alpha, beta, lipschitz, num_regions, top_z: int, active_z=None,
                           step_valid=None, chunk_size: int = 128, strategy: str = "by_region",
                           target_distance: DistanceFn = None):
    """`vmap(generate_goal)` over B envs, env e in region n_e, without a (B, C, S, G) copy.

    The g*-free part of c (values, diversity against the other regions' goals) is computed once
    per region, (N, C, S). Only ‖φ(s_t) − g*_e‖ needs B·C·S work; it is reduced to min_t c at
    once, in chunks of `chunk_size` envs sorted by region, so a chunk meets one or two regions.
    The goal's step is then recomputed for the one chosen trajectory per env.

    strategy='by_region' (default): a scan over chunks; in each, a while loop over the distinct
    regions of the chunk (one or two, the envs being sorted) compares the chunk's targets with
    that region's states broadcast — no per-env copy, so scratch memory is O(chunk · C) and the
    work ≈ B·C·S·(1 + (N−1)·chunk/B). Under an outer vmap (sweeps) a chunk loops as many times as
    its most fragmented member needs. strategy='gather': `lax.map` over chunks, each env gathering
    its region's states; XLA may materialise the gathered (chunk, C, S, G) block.

    Args:
      achieved: (N, C, S, G). traj_valid: (N, C) bool. traj_values: (N, C) V(x_z), or
        (N, C, S) V per candidate state, scaled by `value_scale`. traj_tasks: (N, C, D) keys
        x_z. region_ids: (B,) int in [0, N).
      target_tasks: (B, D) x*_e. target_goals: (B, G) g*_e. region_goals: (N, G) ĝ_j with
        region_goal_valid (N,) bool; an env's own region is masked out of its diversity term.
      step_valid: optional (N, C, S) bool; default every step of a valid trajectory.
      Other keywords as in `generate_goal` (target_distance included); chunk_size and strategy
      are static.
    Returns: goals (B, G), traj_index (B,) int32, step_index (B,) int32 (−1: none valid).
    """
    if strategy not in ("by_region", "gather"):
        raise ValueError(f"strategy={strategy!r} unknown; use 'by_region' or 'gather'")
    to_target = target_distance or euclidean
    achieved, traj_valid, traj_values, traj_tasks, region_ids, target_tasks, target_goals = map(
        jnp.asarray, (achieved, traj_valid, traj_values, traj_tasks, region_ids, target_tasks,
                      target_goals))
    chex.assert_rank([achieved, traj_valid, traj_tasks], [4, 2, 3])
    chex.assert_rank(traj_values, {2, 3})
    chex.assert_rank([region_ids, target_tasks, target_goals, region_goals], [1, 2, 2, 2])
    num_slots, capacity, steps, _ = achieved.shape
    if step_valid is None:
        step_valid = jnp.broadcast_to(traj_valid[..., None], (num_slots, capacity, steps))
    chex.assert_shape(step_valid, (num_slots, capacity, steps))
    others = region_goal_valid[None, :] & ~jnp.eye(num_slots, dtype=bool)  # (N, N)
    region_cost = jax.vmap(_region_cost, in_axes=(0, 0, 0, 0, None, 0, None, None, None))(
        achieved, step_valid, traj_values, traj_valid, region_goals, others,
        beta, lipschitz, num_regions)  # (N, C, S)
    pick = functools.partial(_pick_trajectory, alpha=alpha, top_z=top_z, active_z=active_z)

    def finish(n, z, found, goal_star):
        """One env: recompute c for the chosen trajectory only (cheaper than an argmin over
        (C, S)), and fall back to g* when nothing was found."""
        n = jnp.minimum(n, num_slots - 1)  # padding envs (n = N) are never found
        t = jnp.argmin(to_target(achieved[n, z], goal_star) + region_cost[n, z])
        goal = jnp.where(found, achieved[n, z, t], goal_star)
        return goal, jnp.where(found, z, -1).astype(jnp.int32), jnp.where(found, t, -1).astype(
            jnp.int32)

    def gather_env(env):
        n, goal_star, task_star = env
        cost = to_target(achieved[n], goal_star) + region_cost[n]  # (C, S), reduced at once
        z, found = pick(jnp.min(cost, axis=-1), euclidean(traj_tasks[n], task_star))
        return finish(n, z, found, goal_star)

    def by_region_chunk(_, chunk):
        ids, goal_star, task_star = chunk  # (k,) sorted, (k, G), (k, D)

        def region_run(carry):
            """The chunk's envs of region n against its states, broadcast (no per-env copy)."""
            n, min_cost, task_dist = carry
            cost = (to_target(achieved[n], goal_star[:, None, None, :])
                    + region_cost[n])  # (k, C, S)
            mine = (ids == n)[:, None]
            min_cost = jnp.where(mine, jnp.min(cost, axis=-1), min_cost)
            task_dist = jnp.where(mine, euclidean(traj_tasks[n], task_star[:, None, :]), task_dist)
            next_n = jnp.min(jnp.where(ids > n, ids, num_slots))  # the next run of the chunk
            return next_n, min_cost, task_dist

        # One trip per distinct region in the chunk (ids are sorted; padding is N).
        start = (ids[0], jnp.full((ids.shape[0], capacity), jnp.inf),
                 jnp.zeros((ids.shape[0], capacity)))
        _, min_cost, task_dist = jax.lax.while_loop(
            lambda carry: carry[0] < num_slots, region_run, start)
        z, found = jax.vmap(pick)(min_cost, task_dist)
        return None, jax.vmap(finish)(ids, z, found & (ids < num_slots), goal_star)

    num_envs = region_ids.shape[0]
    order = jnp.argsort(region_ids)
    envs = (region_ids[order], target_goals[order], target_tasks[order])
    if strategy == "gather":
        goals, z, t = jax.lax.map(gather_env, envs, batch_size=min(chunk_size, num_envs))
    else:
        chunk = min(chunk_size, num_envs)
        pad = -num_envs % chunk  # padding envs get region N: no region's run claims them
        envs = (jnp.pad(envs[0], (0, pad), constant_values=num_slots),
                *(jnp.pad(x, ((0, pad), (0, 0))) for x in envs[1:]))
        envs = jax.tree.map(lambda x: x.reshape(-1, chunk, *x.shape[1:]), envs)
        _, out = jax.lax.scan(by_region_chunk, None, envs)
        goals, z, t = (x.reshape(-1, *x.shape[2:])[:num_envs] for x in out)
    # `order` is a permutation: unique scatter indices, so the un-sort is deterministic.
    unsort = lambda x: jnp.zeros_like(x).at[order].set(x)  # noqa: E731
    return unsort(goals), unsort(z), unsort(t)


# --------------------------------------------------------------------------------------------
# Anti-goal (§3.2)


def anti_goal(achieved, step_values, step_valid, *, fallback=None) -> jax.Array:
    """§3.2: the visited state whose value is nearest the mean value of the valid states.

    Args: achieved (..., G) φ(s); step_values (...) their values; step_valid (...) bool, same
      leading shape (e.g. (C, T) for one region). fallback: (G,) returned when no state is
      valid (e.g. ḡ* = φ(s0) before the region holds a trajectory); zeros if omitted.
    Returns: (G,). Ties go to the first state in row-major order.
    """
    chex.assert_equal_shape([achieved[..., 0], step_values, step_valid])
    points = achieved.reshape(-1, achieved.shape[-1])
    values, valid = step_values.reshape(-1), step_valid.reshape(-1)
    count = jnp.sum(valid)
    mean = jnp.sum(jnp.where(valid, values, 0.0)) / jnp.maximum(count, 1)
    nearest = jnp.argmin(jnp.where(valid, jnp.abs(values - mean), jnp.inf))
    if fallback is None:
        fallback = jnp.zeros(points.shape[-1], points.dtype)
    return jnp.where(count > 0, points[nearest], fallback)
