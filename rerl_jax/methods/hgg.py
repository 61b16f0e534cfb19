"""HGG baseline (Ren et al. 2019, "Exploration via Hindsight Goal Generation"): DDPG/TD3 + HER
whose exploration goals are hindsight goals chosen by a min-cost matching of the iteration's
tasks to achieved trajectories (docs/ALGORITHM.md §18).

Per iteration, for the B tasks (φ(s_0^i), g*^i) the resets drew and a pool of P ≥ B achieved
trajectories τ^j (the most recent P of the HER buffer that moved, as the authors' pool of the
last 1000 trajectories that moved):

    w_ij = c·‖φ(s_0^i) − φ(s_0^j)‖ + min_t ( ‖g*^i − φ(s_t^j)‖ − V(s_0^j, φ(s_t^j))·(1−γ)·D/L )

with V the learner's value clipped to [−1/(1−γ), 0], D the task space's diameter (the largest
‖g* − φ(s_0)‖ over 1000 resets, as the authors estimate it) and c, L = `hp.hgg.c`,
`hp.hgg.lipschitz` (authors: 3, 5). Each task gets a distinct trajectory by the assignment of
least total cost (`assignment.auction_assignment`, on the device; the authors run a min-cost
flow on the host), and its goal is φ(s_t^j) at the minimising t. The episode is then
conditioned on that goal with HER's sparse reward; success is still scored against g*.
`hgg.goal_distance = geodesic` measures ‖g*^i − φ(s_t^j)‖ and D along the maze instead (the
env's path-length table, `envs/geodesic.py`), the obstacle-aware reading of G-HGG.

The proposer's state is the last assignment's diagnostics (`HGGState`, metrics `hgg/<name>`):
the auction's rounds, whether it converged, the pool's valid share.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rerl_jax.assignment import auction_assignment
from rerl_jax.goals import euclidean, sparse_reward
from rerl_jax.methods.base import Method, Proposal

MOVED = 0.01  # the authors keep a trajectory in the pool only if ‖φ(s_0) − φ(s_T)‖ > 0.01


class HGGState(NamedTuple):
    """The latest proposal's assignment, as metrics (scalars, float32 but the rounds)."""

    auction_rounds: jax.Array  # () int32 bidding rounds of the auction (all ε phases)
    auction_converged: jax.Array  # () 1.0 if it ended optimal within K·ε_min, 0.0 at max_rounds
    pool_valid: jax.Array  # () share of the P pool slots holding a trajectory that moved


def init_state(ctx, goal_size, key) -> HGGState:
    del ctx, goal_size, key
    return HGGState(auction_rounds=jnp.zeros((), jnp.int32),
                    auction_converged=jnp.ones((), jnp.float32),
                    pool_valid=jnp.zeros((), jnp.float32))


def state_metrics(state: HGGState) -> dict:
    return {f"hgg/{name}": jnp.asarray(value, jnp.float32)
            for name, value in state._asdict().items()}


def rounds_per_check(cfg) -> int:
    """`hgg.rounds_per_check`, its 0 resolved for the default backend: 8 on a GPU (where each
    loop iteration's stop condition is read back to the host), 1 elsewhere."""
    return cfg.hgg.rounds_per_check or (8 if jax.default_backend() == "gpu" else 1)


def pool_size(cfg, capacity: int) -> int:
    """P: `hgg.pool_size`, or 0 = min(2·B, the buffer's capacity)."""
    return cfg.hgg.pool_size or min(2 * cfg.num_envs, capacity)


def estimate_diameter(env, num_resets: int = 1000, seed: int = 0, distance=None) -> float:
    """D: the largest d(g*, φ(s_0)) over `num_resets` resets (the authors' max_dis), d
    Euclidean unless `distance` (a `goals.DistanceFn`) is given."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_resets))
    starts = jax.vmap(env.achieved_goal)(states)
    if distance is None:
        return float(np.max(np.linalg.norm(np.asarray(states.info["target"] - starts), axis=-1)))
    return float(np.max(np.asarray(distance(states.info["target"], starts))))


def pool_values(memory, slots, value_fn):
    """(P, T+1) V(s_0^j, φ(s_t^j), ḡ = 0) of the pool's trajectories (memory region 0)."""
    start_obs = memory.obs[0, slots, 0]  # (P, O)
    achieved = memory.achieved[0, slots]  # (P, T+1, G)
    obs = jnp.broadcast_to(start_obs[:, None], achieved.shape[:2] + start_obs.shape[-1:])
    return value_fn(obs, achieved, jnp.zeros_like(achieved))


def match_costs(starts, targets, pool_starts, pool_achieved, pool_step_valid, pool_valid,
                scaled_values, c, chunk_size: int = 64, target_distance=None):
    """The HGG costs of B tasks against P trajectories (module docstring).

    Shapes: starts, targets (B, G); pool_starts (P, G) φ(s_0^j); pool_achieved (P, S, G);
    pool_step_valid (P, S) bool; pool_valid (P,) bool; scaled_values (P, S) V·(1−γ)·D/L;
    target_distance: static `goals.DistanceFn` of ‖g* − φ(s_t)‖ (default Euclidean; the start
    gap stays Euclidean).
    Returns: cost (B, P) — a trajectory not in the pool costs 1 more than the dearest real
    pair, so it is only assigned where too few trajectories are valid — and best_t (B, P) int32,
    the minimising step.
    """
    distance = target_distance or euclidean

    def chunk(task):
        start, target = task  # (G,), (G,)
        to_target = distance(pool_achieved, target)  # (P, S)
        res = jnp.where(pool_step_valid, to_target - scaled_values, jnp.inf)
        best_t = jnp.argmin(res, axis=-1).astype(jnp.int32)
        start_gap = jnp.sqrt(jnp.sum(jnp.square(pool_starts - start), axis=-1))
        return jnp.min(res, axis=-1) + c * start_gap, best_t

    cost, best_t = jax.lax.map(chunk, (starts, targets), batch_size=min(chunk_size,
                                                                        starts.shape[0]))
    usable = pool_valid[None, :] & jnp.isfinite(cost)
    dearest = jnp.max(jnp.where(usable, cost, -jnp.inf))
    dearest = jnp.where(jnp.isfinite(dearest), dearest, 0.0)
    return jnp.where(usable, cost, dearest + 1.0), best_t


def make_propose(diameter: float, target_distance=None):
    """The proposer with the task space's diameter D fixed (measured at build) and the distance
    to g* of its cost (`goals.DistanceFn`; None = Euclidean)."""

    def propose(ctx, memory, goal_state, tasks, key, hp, progress, first, value_fn):
        del key, progress, goal_state  # the state is only the last proposal's diagnostics
        cfg = ctx.cfg
        num_envs = tasks.targets.shape[0]
        capacity = memory.valid.shape[1]
        size = pool_size(cfg, capacity)
        # The most recent `size` slots of the ring buffer (region 0 is HGG's only buffer).
        slots = (memory.pointer[0] - 1 - jnp.arange(size)) % capacity
        achieved = memory.achieved[0, slots]  # (P, T+1, G)
        moved = jnp.linalg.norm(achieved[:, -1] - achieved[:, 0], axis=-1) > MOVED
        pool_valid = memory.valid[0, slots] & moved
        valid_share = jnp.mean(pool_valid.astype(jnp.float32))
        if cfg.hgg.pool_fill == "repeat":
            # Slot k takes the (k mod n)-th of the n real trajectories, newest first.
            real_first = jnp.argsort(~pool_valid, stable=True)
            pick = real_first[jnp.arange(size) % jnp.maximum(jnp.sum(pool_valid), 1)]
            slots, achieved, pool_valid = slots[pick], achieved[pick], pool_valid[pick]
        step_valid = ~memory.done[0, slots]  # states before the terminal
        scale = (1.0 - hp.gamma) * diameter / hp.hgg.lipschitz
        values = pool_values(memory, slots, value_fn) * scale
        cost, best_t = match_costs(tasks.starts, tasks.targets, achieved[:, 0], achieved,
                                   step_valid, pool_valid, values, hp.hgg.c,
                                   cfg.hgg.chunk_size, target_distance)
        assignment = auction_assignment(cost, rel_eps_min=cfg.hgg.rel_eps,
                                        rounds_per_check=rounds_per_check(cfg))
        matched = assignment.columns  # (B,)
        envs = jnp.arange(num_envs)
        goals = achieved[matched, best_t[envs, matched]]
        # Before the pool holds a trajectory, and for tasks matched to none: g = g*.
        use = pool_valid[matched] & ~first
        goals = jnp.where(use[:, None], goals, tasks.targets)
        proposal = Proposal(
            region_ids=jnp.zeros(num_envs, jnp.int32), goals=goals,
            anti_goals=jnp.zeros_like(goals), targets=tasks.targets,
            temperature=jnp.zeros(()), region_probs=jnp.ones(1))
        goal_state = HGGState(auction_rounds=assignment.rounds,
                              auction_converged=assignment.converged.astype(jnp.float32),
                              pool_valid=valid_share)
        return proposal, goal_state, memory

    return propose


def configure(method, cfg):
    """Check the pool against B and the buffer; measure D unless `hgg.max_distance` is set; with
    `hgg.goal_distance = geodesic`, the env's path lengths for the cost and D."""
    from rerl_jax.config import ConfigError  # noqa: PLC0415 (config imports no method)
    from rerl_jax.train import make_env  # noqa: PLC0415 (train imports the methods)

    capacity = cfg.region_capacity * cfg.num_regions  # HER's one buffer of N·C trajectories
    size = pool_size(cfg, capacity)
    if not cfg.num_envs <= size <= capacity:
        raise ConfigError(f"hgg.pool_size must be in [num_envs, N·C] = [{cfg.num_envs}, "
                          f"{capacity}] (each env needs its own trajectory), got {size}")
    env = make_env(cfg)
    table = env.geodesic_table() if cfg.hgg.goal_distance == "geodesic" else None
    distance = table.distance if table is not None else None
    diameter = cfg.hgg.max_distance or estimate_diameter(env, distance=distance)
    return dataclasses.replace(method, propose=make_propose(diameter, distance))


HGG = Method(
    name="hgg",
    learner="ddpg",
    propose=make_propose(1.0),  # replaced by `configure` with the measured diameter
    reward=sparse_reward,
    reward_range=(-1.0, 0.0),
    uses_regions=False,
    episodic=False,
    description="HGG + DDPG: hindsight goals by a min-cost matching of tasks to achieved "
                "trajectories, HER relabelling, sparse reward",
    eval_anti_goal="zero",
    configure=configure,
    config_section="hgg",
    init_state=init_state,
    state_metrics=state_metrics,
)
