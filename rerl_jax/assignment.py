"""Min-cost one-to-one assignment on the device: Bertsekas' auction algorithm with ε-scaling.

HGG (Ren et al. 2019) gives each of K tasks one hindsight trajectory of a pool of P ≥ K by a
min-cost bipartite matching (the authors solve it as a min-cost flow on the host). Here it runs
inside the compiled iteration: fixed shapes, `lax.while_loop`, no host callback.

The auction maximises the benefit a_ij = −w_ij over K persons (tasks) and P objects
(trajectories). Persons bid in parallel (the Jacobi auction): every unassigned person i finds its
best object j₁ and the second-best value v₂ at prices p and offers p_{j₁} + (v₁ − v₂) + ε; each
object goes to its highest bidder at that offer, its previous owner is unassigned again. A phase
ends when every person holds an object. ε-scaling runs phases at ε = ε₀, ε₀/θ, …, ε_min, each
from the prices and the assignment the last one left: a person still within the new ε of its
best value keeps its object, the others bid anew. Against every person bidding anew each
phase, keeping those pairs cut the rounds 1.1–49× on the six cost structures of
`experiments/bench/assignment.py` at K = 256, P = 512 (session 21), with the same optimum; at
K = 64, P = 128 one of them (kernels.py's) took more (600 against 485).

Optimality (asymmetric assignment, Bertsekas, Castañon & Tsaknakis 1993): an assignment is
within K·ε of the optimum if ε-complementary slackness holds (every person within ε of its best
value, what a forward phase ends with) and no unassigned object is priced above λ, the lowest
price of an assigned one. With K < P an object priced by an earlier phase but not taken in this
one breaks the second condition, so each phase ends with reverse rounds: every such object bids
for persons (best value a_ij − π_i against the persons' profits π), taking its best person at
price max(λ, ω − ε) (ω its second-best value), or settling at λ where it cannot win one.
Padding to P × P with dummy persons would also do, but then P − K identical dummies bid
against each other in steps of ε.

Exactness: with K·ε_min below the smallest gap between the optimum's cost and any other
assignment's, the result is an optimum. Costs are float32, so ε_min is set relative to the cost
range (`rel_eps_min`, default 1e-6: totals within K·1e-6·range of the optimum, and equal to
scipy's on every test problem); a larger `rel_eps_min` is the approximate mode (fewer rounds).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Assignment(NamedTuple):
    """The result for a K × P cost matrix (K ≤ P)."""

    columns: jax.Array  # (K,) int32 the trajectory of each task; all distinct
    total_cost: jax.Array  # () Σ_i w[i, columns[i]]
    converged: jax.Array  # () bool: the ε_min phase ran and both optimality conditions hold
    # (False when `max_rounds` stopped it first)
    rounds: jax.Array  # () int32 bidding rounds run (all phases)


def _top2(values, rotation):
    """(R, M) -> per row the best value, the second-best value and the best index (int32); with
    M = 1 the second value is −inf (no competitor).

    Of equal best values row r takes the first at or after column `rotation[r]` (cyclically).
    The auction is exact under any choice among ties; spreading them matters for its speed. With
    all rows choosing the lowest index, K persons facing equal objects (HGG's first iteration,
    when no trajectory is in the pool and every cost is the same) win one object a round: K
    rounds where one suffices.

    Written with max/argmin rather than `lax.top_k`: on XLA's CPU backend top_k with its outputs
    sliced ran ≈ 60× slower than these reductions at 1024 × 2048 (session 21).
    """
    num_rows, num_cols = values.shape
    if num_cols == 1:
        return values[:, 0], jnp.full(num_rows, -jnp.inf), jnp.zeros(num_rows, jnp.int32)
    columns = jnp.arange(num_cols, dtype=jnp.int32)
    best = jnp.max(values, axis=-1)
    cyclic = (columns[None, :] - rotation[:, None]) % num_cols  # column's place in row's order
    place = jnp.min(jnp.where(values == best[:, None], cyclic, num_cols), axis=-1)
    first = (place + rotation) % num_cols
    second = jnp.max(jnp.where(columns[None, :] == first[:, None], -jnp.inf, values), axis=-1)
    return best, second, first.astype(jnp.int32)


def auction_assignment(cost: jax.Array, *, rel_eps_min: float = 1e-6, scaling: float = 5.0,
                       max_rounds: int = 100_000, rounds_per_check: int = 1) -> Assignment:
    """Assign each row of `cost` (K, P), K ≤ P, to a distinct column, minimising the total.

    Args:
      cost: (K, P) finite costs (+inf is not allowed: use a large finite cost instead).
      rel_eps_min: the last phase's ε as a fraction of the cost range max(w) − min(w) (floored
        at 1e-30 so a constant matrix terminates); the total is within K·ε_min of the optimum.
      scaling: θ > 1, ε shrinks by this factor per phase.
      max_rounds: cap on the bidding rounds of all phases together (then `converged` is False
        and the rows still unassigned get the columns left over, in index order).
      rounds_per_check: static; bidding rounds per iteration of the `while_loop`s, the stop
        condition checked between iterations. A round past the stop changes nothing (masked),
        so the result and `rounds` are the same for every value; on a GPU each iteration's
        condition is read back to the host, so > 1 trades those reads for masked rounds.
    Returns: `Assignment`.
    """
    num_rows, num_cols = cost.shape
    if num_rows > num_cols:
        raise ValueError(f"auction_assignment needs K <= P (rows <= columns), got {cost.shape}")
    if not scaling > 1:
        raise ValueError(f"scaling must be > 1, got {scaling}")
    if rounds_per_check < 1:
        raise ValueError(f"rounds_per_check must be >= 1, got {rounds_per_check}")
    cost = jnp.asarray(cost, jnp.float32)
    if num_cols == 1:  # one column: nothing to choose
        return Assignment(columns=jnp.zeros(1, jnp.int32), total_cost=cost[0, 0],
                          converged=jnp.bool_(True), rounds=jnp.int32(0))
    span = jnp.max(cost) - jnp.min(cost)
    benefit = jnp.max(cost) - cost  # in [0, span]; a constant shift changes no assignment
    benefit_t = benefit.T  # (P, K) for the reverse rounds, transposed once outside the loops
    eps_min = jnp.maximum(rel_eps_min * span, 1e-30)
    eps_start = jnp.maximum(span / 4.0, eps_min)
    persons = jnp.arange(num_rows, dtype=jnp.int32)
    # Where ties, person i looks first at object i·P/K and object j at person j mod K (_top2).
    person_start = (persons * (num_cols // num_rows)).astype(jnp.int32)
    object_start = jnp.arange(num_cols, dtype=jnp.int32) % num_rows
    no_owner = jnp.full(num_cols, num_rows, jnp.int32)  # owner of each object (K = none)
    no_object = jnp.full(num_rows, num_cols, jnp.int32)  # object of each person (P = none)

    def holdings(owner):
        """owner (P,) -> (K,) the object each person holds (P = none)."""
        return no_object.at[owner].set(jnp.arange(num_cols, dtype=jnp.int32), mode="drop")

    def bid_round(state):
        """Forward: every unassigned person bids for its best object."""
        prices, owner, eps, rounds = state
        unassigned = holdings(owner) == num_cols
        v1, v2, first = _top2(benefit - prices[None, :], person_start)
        offer = jnp.where(unassigned, prices[first] + (v1 - v2) + eps, -jnp.inf)
        best = jnp.full(num_cols, -jnp.inf).at[first].max(offer)  # per object
        # Of equal highest offers the lowest person index wins (deterministic).
        winner = no_owner.at[first].min(
            jnp.where(unassigned & (offer == best[first]), persons, num_rows))
        has_bid = winner < num_rows
        return (jnp.where(has_bid, best, prices), jnp.where(has_bid, winner, owner), eps,
                rounds + 1)

    def too_dear(prices, owner, floor):
        """(P,) bool: objects nobody holds, priced above the floor λ."""
        return (owner == num_rows) & (prices > floor)

    def reverse_round(state):
        """Reverse: every unassigned object priced above λ bids for its best person."""
        prices, owner, profits, floor, eps, rounds = state
        bidding = too_dear(prices, owner, floor)
        b1, w2, first = _top2(benefit_t - profits[None, :], object_start)  # per object
        settles = bidding & (floor >= b1 - eps)  # cannot win anyone: its price drops to λ
        bidding = bidding & ~settles
        new_price = jnp.maximum(floor, w2 - eps)
        offer = jnp.where(bidding, benefit_t[jnp.arange(num_cols), first] - new_price, -jnp.inf)
        best = jnp.full(num_rows, -jnp.inf).at[first].max(offer)  # per person: its new profit
        objects = jnp.arange(num_cols, dtype=jnp.int32)
        won = no_object.at[first].min(
            jnp.where(bidding & (offer == best[first]), objects, num_cols))  # (K,)
        switches = won < num_cols
        old = jnp.where(switches, holdings(owner), num_cols)  # freed (price unchanged)
        owner = owner.at[old].set(num_rows, mode="drop")
        owner = owner.at[jnp.where(switches, won, num_cols)].set(persons, mode="drop")
        prices = jnp.where(settles, floor, prices)
        prices = prices.at[jnp.where(switches, won, num_cols)].set(
            new_price[jnp.clip(won, 0, num_cols - 1)], mode="drop")
        profits = jnp.where(switches, best, profits)
        return prices, owner, profits, floor, eps, rounds + 1

    def still_fit(prices, owner, eps):
        """(P,) owner with the persons that are no longer within ε of their best value (at the
        new ε) let go; the others keep their object."""
        holding = holdings(owner)
        held = jnp.clip(holding, 0, num_cols - 1)
        own_value = benefit[persons, held] - prices[held]
        fits = (holding < num_cols) & (own_value >= jnp.max(benefit - prices[None, :], -1) - eps)
        return jnp.where((owner < num_rows) & fits[jnp.clip(owner, 0, num_rows - 1)], owner,
                         num_rows)

    def repeated(round_fn, running):
        """The loop body: `rounds_per_check` rounds, each one masked once `running` is False."""
        if rounds_per_check == 1:
            return round_fn

        def guarded(state, _):
            new = round_fn(state)
            return jax.tree.map(lambda a, b: jnp.where(running(state), a, b), new, state), None

        return lambda state: jax.lax.scan(guarded, state, None, length=rounds_per_check,
                                          unroll=True)[0]

    def forward_running(s):
        # A person holds at most one object: someone is unassigned iff fewer than K are held.
        return (jnp.sum(s[1] < num_rows) < num_rows) & (s[3] < max_rounds)

    def reverse_running(s):
        return jnp.any(too_dear(s[0], s[1], s[3])) & (s[5] < max_rounds)

    def run_phase(prices, owner, eps, rounds):
        """From the last phase's prices and the pairs still ε-fit, the persons without an
        object bid until all hold one (forward rounds), then reverse rounds until no
        unassigned object is priced above λ (or the cap)."""
        prices, owner, _, rounds = jax.lax.while_loop(
            forward_running, repeated(bid_round, forward_running),
            (prices, still_fit(prices, owner, eps), eps, rounds))
        holding = holdings(owner)
        held = jnp.clip(holding, 0, num_cols - 1)
        profits = benefit[persons, held] - prices[held]
        floor = jnp.min(jnp.where(owner < num_rows, prices, jnp.inf))
        prices, owner, _, _, _, rounds = jax.lax.while_loop(
            reverse_running, repeated(reverse_round, reverse_running),
            (prices, owner, profits, floor, eps, rounds))
        return prices, owner, rounds, floor

    def scaling_phase(state):
        prices, owner, eps, rounds, _, _ = state
        prices, owner, rounds, floor = run_phase(prices, owner, eps, rounds)
        return (prices, owner, jnp.maximum(eps / scaling, eps_min), rounds, eps <= eps_min,
                floor)

    prices, owner, _, rounds, reached_eps_min, floor = jax.lax.while_loop(
        lambda s: ~s[4] & (s[3] < max_rounds), scaling_phase,
        (jnp.zeros(num_cols), no_owner, eps_start, jnp.int32(0), jnp.bool_(False),
         jnp.float32(0.0)))
    holding = holdings(owner)
    converged = (reached_eps_min & jnp.all(holding < num_cols)
                 & ~jnp.any(too_dear(prices, owner, floor)))
    # After the cap: the objects nobody holds go to the persons holding none, in index order.
    free = jnp.argsort(owner < num_rows, stable=True)  # unheld objects first
    lacking_rank = jnp.clip(jnp.cumsum(holding == num_cols) - 1, 0, num_cols - 1)
    columns = jnp.where(holding == num_cols, free[lacking_rank], holding).astype(jnp.int32)
    total = jnp.sum(cost[persons, columns])
    return Assignment(columns=columns, total_cost=total, converged=converged, rounds=rounds)
