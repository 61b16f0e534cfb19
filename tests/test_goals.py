"""Goal kernels (Eq. 2, 5, 9–11) against plain numpy / Python-loop references."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import goals

# --------------------------------------------------------------------------------------------
# References (float64 numpy, loops)


def ref_reward(achieved, goal, anti_goal, threshold):
    d = np.linalg.norm(achieved - goal)
    return 1.0 if d <= threshold else min(0.0, -d + np.linalg.norm(achieved - anti_goal))


def ref_probabilities(values, valid, temperature):
    if not valid.any():
        return np.full(len(values), 1.0 / len(values))
    logits = np.where(valid, values / temperature, -np.inf)
    e = np.where(valid, np.exp(logits - logits[valid].max()), 0.0)
    return e / e.sum()


def ref_goal(ach, step_valid, values, traj_valid, tasks, task, target, others, others_valid,
             alpha, beta, lipschitz, num_regions, top_z, active_z=None, to_target=None):
    """Eq. 9–11 by loops; `to_target(a, b)` is the distance to g* (default Euclidean)."""
    to_target = to_target or (lambda a, b: np.linalg.norm(a - b))
    num_traj, steps, _ = ach.shape
    inv_beta = 0.0 if np.isinf(beta) else 1.0 / beta
    cost = np.full((num_traj, steps), np.inf)
    for z in range(num_traj):
        for t in range(steps):
            if traj_valid[z] and step_valid[z, t]:
                spread = sum(np.linalg.norm(ach[z, t] - others[j])
                             for j in range(len(others)) if others_valid[j])
                value = values[z] if values.ndim == 1 else values[z, t]  # V(x_z) or per state
                cost[z, t] = (to_target(ach[z, t], target) - value / lipschitz
                              - inv_beta * spread / num_regions)
    w = [alpha * np.linalg.norm(tasks[z] - task) + cost[z].min() for z in range(num_traj)]
    ranked = [z for z in np.argsort(w, kind="stable") if np.isfinite(w[z])]
    kept = ranked[:min(top_z, top_z if active_z is None else active_z)]
    if not kept:
        return target, -1, -1
    best = kept[0]
    for z in kept[1:]:
        if cost[z].min() < cost[best].min():
            best = z
    t = int(np.argmin(cost[best]))
    return ach[best, t], best, t


def ref_anti_goal(ach, values, valid, fallback):
    points, v, m = ach.reshape(-1, ach.shape[-1]), values.reshape(-1), valid.reshape(-1)
    if not m.any():
        return fallback
    mean = v[m].mean()
    best = min((abs(v[i] - mean), i) for i in range(len(v)) if m[i])[1]
    return points[best]


def random_region(rng, num_traj=12, steps=7, goal_size=2, num_others=4):
    """One region's inputs with random masks; keys x = (φ(s0), g, ḡ), D = 3G."""
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return dict(
        achieved=f32(rng.normal(size=(num_traj, steps, goal_size)) * 2),
        step_valid=rng.random((num_traj, steps)) < 0.7,
        traj_values=f32(rng.normal(size=num_traj)),
        traj_valid=rng.random(num_traj) < 0.7,
        traj_tasks=f32(rng.normal(size=(num_traj, 3 * goal_size))),
        target_task=f32(rng.normal(size=3 * goal_size)),
        target_goal=f32(rng.normal(size=goal_size) * 2),
        other_goals=f32(rng.normal(size=(num_others, goal_size)) * 2),
        other_valid=rng.random(num_others) < 0.7)


ARG_ORDER = ("achieved", "step_valid", "traj_values", "traj_valid", "traj_tasks", "target_task",
             "target_goal", "other_goals", "other_valid")


def call_ref(inputs, **hp):
    return ref_goal(*(np.asarray(inputs[k], np.float64) if inputs[k].dtype != bool else inputs[k]
                      for k in ARG_ORDER), **hp)


# --------------------------------------------------------------------------------------------
# Eq. 2


def test_intrinsic_reward_matches_reference_under_jit_and_vmap():
    rng = np.random.default_rng(0)
    ach, goal, anti = (np.float32(rng.normal(size=(64, 2))) for _ in range(3))
    goal[:16] = ach[:16] + 0.1  # some successes
    threshold = 0.5
    got = jax.jit(jax.vmap(goals.intrinsic_reward, (0, 0, 0, None)))(ach, goal, anti, threshold)
    want = [ref_reward(a, g, b, threshold) for a, g, b in zip(ach, goal, anti, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert got.dtype == jnp.float32
    assert (np.asarray(got) == 1.0).sum() >= 16 and (np.asarray(got) < 0).any()


def test_sparse_reward():
    got = jax.vmap(goals.sparse_reward, (0, None, None, None))(
        jnp.array([[0.0, 0.0], [0.3, 0.0], [1.0, 0.0]]), jnp.zeros(2), jnp.ones(2), 0.5)
    np.testing.assert_array_equal(got, [0.0, 0.0, -1.0])


# --------------------------------------------------------------------------------------------
# Eq. 5 and the schedules


def test_region_probabilities_match_reference_with_masks():
    rng = np.random.default_rng(1)
    values = np.float32(rng.normal(size=(20, 6)) * 3)
    valid = rng.random((20, 6)) < 0.6
    valid[0] = False  # none valid: uniform
    temps = np.float32(rng.uniform(0.05, 2.0, size=20))
    got = np.asarray(jax.jit(jax.vmap(goals.region_probabilities))(values, valid, temps))
    for i in range(20):
        np.testing.assert_allclose(got[i], ref_probabilities(values[i], valid[i], temps[i]),
                                   rtol=1e-4, atol=1e-6)
        assert np.all(got[i][~valid[i]] == 0.0) or not valid[i].any()
    np.testing.assert_allclose(got[0], np.full(6, 1 / 6))


def test_region_probabilities_finite_at_low_temperature():
    values = jnp.array([500.0, -500.0, 499.99, 3.0, 1e4])
    valid = jnp.array([True, True, True, True, False])
    probs = np.asarray(goals.region_probabilities(values, valid, 0.01))
    assert np.all(np.isfinite(probs))
    np.testing.assert_allclose(probs.sum(), 1.0, rtol=1e-6)
    assert probs[4] == 0.0 and probs[1] == 0.0
    np.testing.assert_allclose(probs[:3], ref_probabilities(
        np.array([500.0, -500.0, 499.99]), np.ones(3, bool), 0.01), rtol=1e-3)


def test_temperature_schedule_is_geometric():
    got = goals.temperature_schedule(jnp.array([-1.0, 0.0, 0.5, 1.0, 2.0]), 1.0, 0.01)
    np.testing.assert_allclose(got, [1.0, 1.0, 0.1, 0.01, 0.01], rtol=1e-5)


def test_value_scale():
    np.testing.assert_allclose(goals.value_scale(0.98), 0.02, rtol=1e-5)
    assert goals.value_scale(0.98, "return") == 1.0
    with pytest.raises(ValueError, match="per_step"):
        goals.value_scale(0.98, "bogus")


# --------------------------------------------------------------------------------------------
# Eq. 9–11


@functools.partial(jax.jit, static_argnames="top_z")
def jit_goal(inputs, alpha, beta, lipschitz, num_regions, active_z, *, top_z):
    return goals.generate_goal(*(inputs[k] for k in ARG_ORDER), alpha=alpha, beta=beta,
                               lipschitz=lipschitz, num_regions=num_regions, top_z=top_z,
                               active_z=active_z)


@pytest.mark.parametrize("alpha, beta", [(0.0, 1.0), (2.0, 0.5), (2.0, np.inf), (5.0, 2.0)])
def test_generate_goal_matches_reference(alpha, beta):
    rng = np.random.default_rng(int(alpha * 10 + min(beta, 9)))
    top_z, lipschitz, num_regions = 4, 5.0, 5.0
    ranking_mattered = False
    for _ in range(12):
        inputs = random_region(rng)
        hp = dict(alpha=alpha, beta=beta, lipschitz=lipschitz, num_regions=num_regions)
        goal, z, t = jit_goal(inputs, **hp, active_z=top_z, top_z=top_z)
        want_goal, want_z, want_t = call_ref(inputs, **hp, top_z=top_z)
        assert (int(z), int(t)) == (want_z, want_t)
        np.testing.assert_array_equal(goal, np.float32(want_goal))
        # Power check: the top-Z cut must change the answer in some of these cases.
        ranking_mattered |= call_ref(inputs, **hp, top_z=12)[1] != want_z
    assert ranking_mattered or alpha == 0.0


def test_generate_goal_vmapped_over_hparams_and_active_z():
    rng = np.random.default_rng(7)
    inputs = random_region(rng, num_traj=16)
    alphas = jnp.array([0.5, 2.0, 4.0, 1.0, 3.0])
    betas = jnp.array([1.0, jnp.inf, 0.3, 2.0, 1.0])
    lips = jnp.array([5.0, 1.0, 2.0, 5.0, 0.5])
    counts = jnp.array([5.0, 3.0, 4.0, 2.0, 5.0])
    active = jnp.array([6, 1, 3, 6, 2])
    goal, z, t = jax.vmap(functools.partial(jit_goal, top_z=6), in_axes=(None, 0, 0, 0, 0, 0))(
        inputs, alphas, betas, lips, counts, active)
    for i in range(5):
        want = call_ref(inputs, alpha=float(alphas[i]), beta=float(betas[i]),
                        lipschitz=float(lips[i]), num_regions=float(counts[i]), top_z=6,
                        active_z=int(active[i]))
        assert (int(z[i]), int(t[i])) == want[1:]
        np.testing.assert_array_equal(goal[i], np.float32(want[0]))


def test_generate_goal_without_valid_trajectory_returns_target():
    inputs = random_region(np.random.default_rng(3))
    inputs["traj_valid"][:] = True
    inputs["step_valid"][:] = False  # valid slots but no valid step: still nothing to pick
    goal, z, t = jit_goal(inputs, 1.0, 1.0, 5.0, 5.0, 4, top_z=4)
    np.testing.assert_array_equal(goal, inputs["target_goal"])
    assert (int(z), int(t)) == (-1, -1)


def test_generate_goal_top_z_larger_than_capacity():
    inputs = random_region(np.random.default_rng(4), num_traj=3)
    inputs["traj_valid"][:] = True
    goal, z, t = jit_goal(inputs, 1.0, 1.0, 5.0, 5.0, None, top_z=50)
    want = call_ref(inputs, alpha=1.0, beta=1.0, lipschitz=5.0, num_regions=5.0, top_z=50)
    assert (int(z), int(t)) == want[1:]


def test_generate_goal_hand_computed_diversity_and_value():
    """Two trajectories, one state each, g* = 0: (1, 0) and (-1.2, 0). ĝ of another region at
    (2, 0). Without diversity the nearer state (1, 0) wins; with β = 1, N = 1 its cost is
    1 − 1 = 0 against 1.2 − 3.2 = −2, so (−1.2, 0) wins. A value V = 3, L = 1 on the far one
    wins without diversity too."""
    inputs = dict(
        achieved=np.array([[[1.0, 0.0]], [[-1.2, 0.0]]], np.float32),
        step_valid=np.ones((2, 1), bool), traj_values=np.zeros(2, np.float32),
        traj_valid=np.ones(2, bool), traj_tasks=np.zeros((2, 6), np.float32),
        target_task=np.zeros(6, np.float32), target_goal=np.zeros(2, np.float32),
        other_goals=np.array([[2.0, 0.0]], np.float32), other_valid=np.ones(1, bool))
    run = lambda beta, inp=inputs: jit_goal(inp, 0.0, beta, 1.0, 1.0, 2, top_z=2)  # noqa: E731
    assert int(run(jnp.inf)[1]) == 0
    assert int(run(1.0)[1]) == 1
    valued = dict(inputs, traj_values=np.array([0.0, 3.0], np.float32))
    assert int(run(jnp.inf, valued)[1]) == 1


def test_generate_goal_hand_computed_task_distance_cut():
    """Z = 1 keeps only the trajectory of smallest w: a far task key excludes the better state."""
    inputs = dict(
        achieved=np.array([[[0.1, 0.0]], [[1.0, 0.0]]], np.float32),
        step_valid=np.ones((2, 1), bool), traj_values=np.zeros(2, np.float32),
        traj_valid=np.ones(2, bool),
        traj_tasks=np.array([[5.0] + [0.0] * 5, [0.0] * 6], np.float32),
        target_task=np.zeros(6, np.float32), target_goal=np.zeros(2, np.float32),
        other_goals=np.zeros((1, 2), np.float32), other_valid=np.zeros(1, bool))
    assert int(jit_goal(inputs, 1.0, 1.0, 5.0, 5.0, None, top_z=1)[1]) == 1
    assert int(jit_goal(inputs, 1.0, 1.0, 5.0, 5.0, None, top_z=2)[1]) == 0
    assert int(jit_goal(inputs, 0.0, 1.0, 5.0, 5.0, None, top_z=1)[1]) == 0


# --------------------------------------------------------------------------------------------
# Batched goal generation == vmap of the kernel


def batched_inputs(rng, num_regions=3, num_traj=10, steps=6, num_envs=13, goal_size=2):
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    traj_valid = rng.random((num_regions, num_traj)) < 0.7
    traj_valid[-1] = False  # an empty region
    return dict(
        achieved=f32(rng.normal(size=(num_regions, num_traj, steps, goal_size)) * 2),
        traj_valid=traj_valid,
        traj_values=f32(rng.normal(size=(num_regions, num_traj))),
        traj_tasks=f32(rng.normal(size=(num_regions, num_traj, 3 * goal_size))),
        region_ids=rng.integers(0, num_regions, num_envs).astype(np.int32),
        target_tasks=f32(rng.normal(size=(num_envs, 3 * goal_size))),
        target_goals=f32(rng.normal(size=(num_envs, goal_size)) * 2),
        region_goals=f32(rng.normal(size=(num_regions, goal_size)) * 2),
        region_goal_valid=np.array([True, True, False]),
        step_valid=rng.random((num_regions, num_traj, steps)) < 0.8)


def vmapped_reference(inp, hp):
    """vmap(generate_goal) over envs, each gathering its region (the copy the batched avoids)."""
    num_regions = inp["region_goals"].shape[0]
    inp = {k: jnp.asarray(v) for k, v in inp.items()}

    def one(n, task, goal):
        others = inp["region_goal_valid"] & (jnp.arange(num_regions) != n)
        return goals.generate_goal(
            inp["achieved"][n], inp["step_valid"][n], inp["traj_values"][n],
            inp["traj_valid"][n], inp["traj_tasks"][n], task, goal, inp["region_goals"],
            others, **hp)

    return jax.jit(jax.vmap(one))(inp["region_ids"], inp["target_tasks"], inp["target_goals"])


def assert_batched_equals_vmapped(inp, hp, strategy, chunk_size=4):
    """The batched entry point's (goals, z, t) equal `vmapped_reference`'s, bit for bit."""
    want = vmapped_reference(inp, hp)
    got = jax.jit(functools.partial(goals.generate_goals_batched, **hp, chunk_size=chunk_size,
                                    strategy=strategy))(**inp)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    return got


@pytest.mark.parametrize("strategy", ["by_region", "gather"])
@pytest.mark.parametrize("chunk_size, beta, active_z", [(4, 1.0, None), (64, np.inf, 2),
                                                        (1, 0.5, 3)])
def test_generate_goals_batched_equals_vmapped_kernel(chunk_size, beta, active_z, strategy):
    inp = batched_inputs(np.random.default_rng(chunk_size))
    hp = dict(alpha=1.5, beta=beta, lipschitz=2.0, num_regions=3.0, top_z=3, active_z=active_z)
    got = assert_batched_equals_vmapped(inp, hp, strategy, chunk_size)
    z = np.asarray(got[1])
    assert np.all(z[inp["region_ids"] == 2] == -1) and np.all(z[inp["region_ids"] < 2] >= 0)
    empty = inp["region_ids"] == 2
    np.testing.assert_array_equal(np.asarray(got[0])[empty], inp["target_goals"][empty])


def test_generate_goals_batched_default_step_mask():
    inp = batched_inputs(np.random.default_rng(11))
    hp = dict(alpha=0.7, beta=1.0, lipschitz=5.0, num_regions=3.0, top_z=4)
    inp["step_valid"] = np.broadcast_to(inp["traj_valid"][..., None], inp["step_valid"].shape)
    want = vmapped_reference(inp, hp)
    del inp["step_valid"]
    got = jax.jit(functools.partial(goals.generate_goals_batched, **hp, chunk_size=5))(**inp)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_generate_goals_batched_under_vmap_over_hparams_and_regions():
    """Sweeps vmap over HParams and seeds (own region ids): the loop over a chunk's regions
    becomes batched, still exact."""
    inp = batched_inputs(np.random.default_rng(12))
    alphas, betas = jnp.array([0.5, 2.0]), jnp.array([1.0, jnp.inf])
    ids = np.stack([inp["region_ids"], np.random.default_rng(13).integers(0, 3, 13)])

    def run(alpha, beta, region_ids):
        return goals.generate_goals_batched(**dict(inp, region_ids=region_ids), alpha=alpha,
                                            beta=beta, lipschitz=2.0, num_regions=3.0, top_z=3,
                                            chunk_size=4)

    got = jax.jit(jax.vmap(run))(alphas, betas, ids)
    for i in range(2):
        want = vmapped_reference(dict(inp, region_ids=ids[i]), dict(
            alpha=alphas[i], beta=betas[i], lipschitz=2.0, num_regions=3.0, top_z=3))
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g[i], w)


def test_generate_goals_batched_rejects_unknown_strategy():
    with pytest.raises(ValueError, match="by_region"):
        goals.generate_goals_batched(**batched_inputs(np.random.default_rng(0)), alpha=1.0,
                                     beta=1.0, lipschitz=1.0, num_regions=3.0, top_z=2,
                                     strategy="magic")


# --------------------------------------------------------------------------------------------
# Anti-goal


def test_anti_goal_matches_reference():
    rng = np.random.default_rng(5)
    ach = np.float32(rng.normal(size=(6, 8, 5, 2)))
    values = np.float32(rng.normal(size=(6, 8, 5)))
    valid = rng.random((6, 8, 5)) < 0.5
    valid[0] = False
    fallback = np.float32(rng.normal(size=(6, 2)))
    got = jax.jit(jax.vmap(lambda a, v, m, f: goals.anti_goal(a, v, m, fallback=f)))(
        ach, values, valid, fallback)
    for i in range(6):
        np.testing.assert_array_equal(got[i], ref_anti_goal(ach[i], values[i], valid[i],
                                                            fallback[i]))
    np.testing.assert_array_equal(got[0], fallback[0])


# --------------------------------------------------------------------------------------------
# Masking N (sweeps): active regions, shape-independent draws


def test_region_probabilities_with_inactive_regions_equal_the_smaller_n():
    values = jnp.array([1.0, 3.0, 2.0, 9.0, 7.0])
    valid = jnp.array([True, True, False, True, True])
    active = jnp.arange(5) < 3
    probs = np.asarray(goals.region_probabilities(values, valid, 0.5, active=active))
    np.testing.assert_array_equal(probs[3:], 0.0)  # the best regions are inactive: p = 0
    np.testing.assert_allclose(probs[:3], goals.region_probabilities(values[:3], valid[:3], 0.5),
                               rtol=1e-6)
    none_valid = goals.region_probabilities(values, jnp.zeros(5, bool), 0.5, active=active)
    np.testing.assert_allclose(none_valid, [1 / 3, 1 / 3, 1 / 3, 0, 0], rtol=1e-6)


def test_active_count():
    assert int(goals.active_count(0, 5)) == 5  # 0 = all allocated
    assert int(goals.active_count(3, 5)) == 3
    assert int(goals.active_count(9, 5)) == 5
    counts = jax.jit(jax.vmap(goals.active_count, in_axes=(0, None)), static_argnums=1)(
        jnp.array([0, 1, 4]), 4)
    np.testing.assert_array_equal(counts, [4, 1, 4])


def test_sample_categorical_ignores_appended_masked_categories():
    """Draws over N′ categories equal those over N > N′ with the extra ones at −inf; their
    frequencies follow the probabilities."""
    key = jax.random.PRNGKey(7)
    logits = jnp.log(jnp.array([0.2, 0.5, 0.3]))
    small = np.asarray(goals.sample_categorical(key, logits, 20000))
    padded = jnp.concatenate([logits, jnp.full(3, -jnp.inf)])
    np.testing.assert_array_equal(goals.sample_categorical(key, padded, 20000), small)
    np.testing.assert_allclose(np.bincount(small, minlength=3) / small.size, [0.2, 0.5, 0.3],
                               atol=0.015)
    assert goals.sample_categorical(key, logits, 4).dtype == jnp.int32
