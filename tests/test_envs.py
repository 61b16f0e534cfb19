"""envs/: contract, compile-once, walls that hold, feasibility, ant health and termination,
registry errors (CPU).

Each env is built and its vmapped reset / step jitted once per session (`harness`); an MJX
ant compiles in ~10-20 s on a laptop CPU, so the ants are stepped only a few dozen times.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import base

B = 4  # envs per batch, everywhere (a new batch size would retrace)
CASES = {
    "ant_maze": ("ant_maze", {}),
    "free_ant": ("free_ant", {}),
    "point_maze": ("point_maze", {}),
    "point_2d": ("point_nd", {"n_dims": 2}),
    "point_3d": ("point_nd", {"n_dims": 3}),
}
OBS_SIZE = {"ant_maze": 29, "free_ant": 29, "point_maze": 4, "point_2d": 4, "point_3d": 6}
ANTS = ("ant_maze", "free_ant")
# The switch back to the ant of before issue 12: no termination, brax's noise on every qpos.
OLD_ANT = {"terminate_when_unhealthy": False, "reset_noise_on": "all", "reset_noise": 0.1}
EXTRA_CASES = {"free_ant_old": ("free_ant", OLD_ANT)}  # harnesses not in the contract sweep


class Harness:
    """An env with its vmapped reset and step, each jitted and allowed to trace once.

    (chex.assert_max_traces keys its counter on the code location, which all harnesses
    share, so traces are counted here instead: same check, one counter per env.)
    """

    def __init__(self, name, overrides):
        self.env = envs.make(name, **overrides)
        self.traces = {"reset": 0, "step": 0}

        def reset(keys):
            self.traces["reset"] += 1
            return jax.vmap(self.env.reset)(keys)

        def step(state, action):
            self.traces["step"] += 1
            return jax.vmap(self.env.step)(state, action)

        self._reset, self._step = jax.jit(reset), jax.jit(step)

    def reset(self, keys):
        out = self._reset(keys)
        assert self.traces["reset"] == 1, "reset traced more than once"
        return out

    def step(self, state, action):
        out = self._step(state, action)
        assert self.traces["step"] == 1, "step traced more than once"
        return out

    def start_at(self, key, qpos_prefix, qvel_prefix):
        """Reset, then overwrite the leading qpos / qvel entries (B, k) of each env.

        mjx.step recomputes everything from qpos / qvel, so this is a valid start state.
        """
        state = self.reset(jax.random.split(key, B))
        ps = state.pipeline_state
        k, kv = qpos_prefix.shape[1], qvel_prefix.shape[1]
        q = ps.qpos.at[:, :k].set(qpos_prefix)
        qd = jnp.zeros_like(ps.qvel).at[:, :kv].set(qvel_prefix)
        return state.replace(pipeline_state=ps.replace(qpos=q, qvel=qd, q=q, qd=qd))


_HARNESSES: dict[str, Harness] = {}


@pytest.fixture(scope="session")
def harness():
    def get(case: str) -> Harness:
        if case not in _HARNESSES:
            _HARNESSES[case] = Harness(*{**CASES, **EXTRA_CASES}[case])
        return _HARNESSES[case]

    return get


def rollout(h: Harness, state, actions_fn, steps: int, key):
    """Step `steps` times with actions_fn(t, key) -> (B, A); returns the list of states."""
    states = [state]
    for t in range(steps):
        key, sub = jax.random.split(key)
        states.append(h.step(states[-1], actions_fn(t, sub)))
    return states


# --- contract -----------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
def test_reset_step_shapes_and_compile_once(harness, case):
    h = harness(case)
    env = h.env
    G, O, A = env.goal_size, env.observation_size, env.action_size
    assert O == OBS_SIZE[case]
    assert A == {"ant_maze": 8, "free_ant": 8}.get(case, G)
    state = h.reset(jax.random.split(jax.random.PRNGKey(0), B))
    states = rollout(h, state, lambda t, k: jax.random.uniform(k, (B, A), minval=-1, maxval=1),
                     3, jax.random.PRNGKey(1))
    reference = jax.tree.structure(state)
    for s in states:
        assert jax.tree.structure(s) == reference  # fixed metrics / info keys
        chex.assert_shape(s.obs, (B, O))
        chex.assert_shape([s.info["target"], s.info["start"]], (B, G))
        chex.assert_shape([s.reward, s.done, s.info["steps"], s.info["truncation"],
                           s.metrics["success"], s.metrics["distance"],
                           s.metrics["unhealthy"]], (B,))
        assert set(s.metrics) == {"success", "distance", "unhealthy"}  # the same in every env
        assert np.all(np.isfinite(np.asarray(s.obs)))
        # A few random steps from the default reset: no ant falls over, so done stays 0.
        assert np.all(np.asarray(s.done) == 0)
        assert np.all(np.asarray(s.metrics["unhealthy"]) == 0)
        # φ(s) is in the observation, and achieved_goal reads it.
        np.testing.assert_allclose(jax.vmap(env.achieved_goal)(s), s.obs[:, :G], atol=1e-6)
    np.testing.assert_array_equal(states[-1].info["steps"], 3)
    np.testing.assert_allclose(state.info["start"], jax.vmap(env.achieved_goal)(state))
    # The target is carried unchanged; a replaced target changes nothing but the metrics.
    np.testing.assert_array_equal(states[-1].info["target"], state.info["target"])


def test_target_does_not_enter_dynamics(harness):
    h = harness("point_maze")
    state = h.reset(jax.random.split(jax.random.PRNGKey(2), B))
    moved = state.replace(info={**state.info, "target": state.info["target"][::-1]})
    action = jnp.ones((B, 2)) * 0.5
    a, b = h.step(state, action), h.step(moved, action)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(b.info["target"], moved.info["target"])


def test_truncation_at_horizon_never_done(harness):
    h = harness("point_2d")
    T = h.env.episode_length
    state = h.reset(jax.random.split(jax.random.PRNGKey(3), B))
    states = rollout(h, state, lambda t, k: jnp.ones((B, 2)), T + 2, jax.random.PRNGKey(4))
    trunc = np.array([np.asarray(s.info["truncation"]) for s in states])  # (T+3, B)
    assert np.all(trunc[:T] == 0) and np.all(trunc[T:] == 1)
    assert all(np.all(np.asarray(s.done) == 0) for s in states)
    # Point envs have no health check: the key is there (same pytree as the ants), always 0.
    assert all(np.all(np.asarray(s.metrics["unhealthy"]) == 0) for s in states)
    assert not h.env.terminate_when_unhealthy


def test_ant_maze_starts_in_start_cell(harness):
    h = harness("ant_maze")
    state = h.reset(jax.random.split(jax.random.PRNGKey(5), B))
    assert np.all(np.abs(np.asarray(state.info["start"])) <= 0.1 + 1e-6)
    z = np.asarray(state.pipeline_state.q[:, 2])
    np.testing.assert_allclose(z, 0.55, atol=0.1 + 1e-6)  # brax's standing pose


# --- ant health, termination, reset noise -------------------------------------------------------

UPSIDE_DOWN = jnp.array([0.0, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0])  # 180° about x, torso z 0.3


def _set_pose(state, qpos_head, joints):
    """Overwrite torso pose qpos[:7] (7,) and joint angles (8,) of every env; qvel 0."""
    ps = state.pipeline_state
    q = jnp.concatenate([jnp.tile(qpos_head, (B, 1)), jnp.tile(joints, (B, 1))], axis=1)
    qd = jnp.zeros_like(ps.qvel)
    return state.replace(pipeline_state=ps.replace(qpos=q, qvel=qd, q=q, qd=qd))


@pytest.mark.parametrize("case", ANTS)
def test_flipped_ant_is_unhealthy_and_done_latches(harness, case):
    h = harness(case)
    assert h.env.terminate_when_unhealthy  # the default
    init = h.env.sys.init_q
    zeros = jnp.zeros((B, 8))
    state = h.reset(jax.random.split(jax.random.PRNGKey(30), B))
    np.testing.assert_array_equal(state.done, 0)
    flipped = h.step(_set_pose(state, UPSIDE_DOWN, init[7:]), zeros)
    np.testing.assert_array_equal(flipped.metrics["unhealthy"], 1)
    np.testing.assert_array_equal(flipped.done, 1)
    # Forced back upright (healthy again): done stays 1 for the rest of the episode.
    upright = _set_pose(flipped, init[:7], init[7:])
    states = rollout(h, upright, lambda t, k: zeros, 3, jax.random.PRNGKey(31))[1:]
    for s in states:
        np.testing.assert_array_equal(s.metrics["unhealthy"], 0)
        np.testing.assert_array_equal(s.done, 1)
    # After the terminal the physics is frozen (nothing reads it; it must stay finite).
    np.testing.assert_array_equal(states[-1].obs, states[0].obs)
    # A reset clears it.
    np.testing.assert_array_equal(h.reset(jax.random.split(jax.random.PRNGKey(32), B)).done, 0)
    # A diverged (non-finite) step is unhealthy and never reaches the state: the last finite
    # one stands in for it.
    nan_qd = state.pipeline_state.qd.at[:, 0].set(jnp.nan)
    broken = state.replace(pipeline_state=state.pipeline_state.replace(qd=nan_qd, qvel=nan_qd))
    after = h.step(broken, zeros)
    np.testing.assert_array_equal(after.done, 1)
    np.testing.assert_array_equal(after.metrics["unhealthy"], 1)
    assert np.all(np.isfinite(np.asarray(after.obs[:, :15])))


def test_fall_causes_name_the_failed_health_condition(harness):
    """env.fall_causes(obs) in base.FALL_CAUSES' order: a flip, a torso below or above the
    healthy range; none for a standing ant (or the point envs), nor for a diverged step (the
    env keeps the last finite state); the names match the eval's fields. ant_maze's ant is
    free_ant's (the same health check and observation)."""
    from envs.ant_maze import AntMaze  # noqa: PLC0415
    from envs.base import FALL_CAUSES  # noqa: PLC0415
    from envs.free_ant import FreeAnt  # noqa: PLC0415
    from rerl_jax.evaluate import EvalResult  # noqa: PLC0415
    from rerl_jax.types import FALL_FIELDS  # noqa: PLC0415

    assert AntMaze.fall_causes is FreeAnt.fall_causes and AntMaze._unhealthy is FreeAnt._unhealthy
    h = harness("free_ant")
    assert FALL_FIELDS[4:] == (*(f"fall_{c}" for c in FALL_CAUSES), "fall_diverged")
    assert set(FALL_FIELDS) <= set(EvalResult._fields)
    causes = jax.jit(jax.vmap(h.env.fall_causes))
    init = h.env.sys.init_q
    z_min, z_max = h.env.healthy_z_range
    state = h.reset(jax.random.split(jax.random.PRNGKey(39), B))
    poses = {(False, False, False): init[:7],
             (True, False, False): UPSIDE_DOWN,
             (False, True, False): init[:7].at[2].set(z_min - 0.05),
             (False, False, True): init[:7].at[2].set(z_max + 0.5),
             (True, False, True): UPSIDE_DOWN.at[2].set(z_max + 0.5)}
    for want, pose in poses.items():
        posed = _set_pose(state, pose, init[7:])  # its obs is stale: observe the pose
        obs = jax.vmap(h.env._observe)(posed.pipeline_state)
        np.testing.assert_array_equal(causes(obs), np.tile(want, (B, 1)))
        unhealthy = jax.vmap(h.env._unhealthy)(posed.pipeline_state)
        np.testing.assert_array_equal(unhealthy, any(want))  # the conditions are the check
    nan_qd = state.pipeline_state.qd.at[:, 0].set(jnp.nan)
    diverged = h.step(state.replace(pipeline_state=state.pipeline_state.replace(
        qd=nan_qd, qvel=nan_qd)), jnp.zeros((B, 8)))
    np.testing.assert_array_equal(diverged.done, 1)
    assert not np.asarray(causes(diverged.obs)).any()
    point = harness("point_maze")
    obs = point.reset(jax.random.split(jax.random.PRNGKey(40), B)).obs
    np.testing.assert_array_equal(jax.vmap(point.env.fall_causes)(obs),
                                  np.zeros((B, len(FALL_CAUSES)), bool))


def test_body_motion_is_the_torso_hop_and_tip_rates_in_its_own_frame(harness):
    """env.body_motion(obs) = [v_z², ω_x² + ω_y²] (PPO's hop and tilt costs): the torso's
    vertical speed and its roll and pitch rates, which MuJoCo's free joint gives in the
    torso's own frame. Checked by the physics: an airborne ant turned 90° about z and given a
    rate about its own x axis tips toward world x (its own x is world y; a world-frame rate
    would tip it toward −y), and one step keeps the measured rates. The yaw rate and the
    horizontal speed do not count; the point envs have none. ant_maze's ant is free_ant's."""
    from envs.ant_maze import AntMaze  # noqa: PLC0415
    from envs.free_ant import FreeAnt  # noqa: PLC0415

    assert AntMaze.body_motion is FreeAnt.body_motion
    h = harness("free_ant")
    init = h.env.sys.init_q
    motion = jax.jit(jax.vmap(h.env.body_motion))
    state = h.reset(jax.random.split(jax.random.PRNGKey(41), B))
    c = np.sqrt(0.5)
    posed = _set_pose(state, jnp.array([0.0, 0.0, 3.0, c, 0.0, 0.0, c]), init[7:])  # yaw 90°
    qd = jnp.zeros_like(posed.pipeline_state.qd).at[:, 3].set(1.5)  # ω about its own x
    posed = posed.replace(pipeline_state=posed.pipeline_state.replace(qd=qd, qvel=qd))
    after = h.step(posed, jnp.zeros((B, 8)))
    w, x, y, z = (np.asarray(after.obs[:, 3 + i]) for i in range(4))
    up_x, up_y = 2 * (x * z + w * y), 2 * (y * z - w * x)  # world x, y of the torso's z axis
    assert np.all(np.abs(up_x) > 0.05) and np.all(np.abs(up_y) < 0.2 * np.abs(up_x))
    got = np.asarray(motion(after.obs))
    qvel = np.asarray(after.obs[:, 15:])
    np.testing.assert_allclose(got[:, 0], qvel[:, 2] ** 2, rtol=1e-6)
    np.testing.assert_allclose(got[:, 1], qvel[:, 3] ** 2 + qvel[:, 4] ** 2, rtol=1e-6)
    assert np.all(got[:, 1] > 1.0)  # the tip's rate, airborne, is kept through the step
    # Pure function of the observation: only v_z, ω_x, ω_y enter.
    obs = np.zeros((4, h.env.observation_size), np.float32)
    obs[:, 15:21] = [[3.0, -2.0, 0.5, 0.0, 0.0, 9.0],  # v_x, v_y, v_z, ω_x, ω_y, ω_z
                     [0.0, 0.0, -2.0, 1.0, -3.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0, 5.0],
                     [0.0] * 6]
    np.testing.assert_allclose(np.asarray(motion(jnp.asarray(obs))),
                               [[0.25, 0.0], [4.0, 10.0], [0.0, 0.0], [0.0, 0.0]])
    point = harness("point_maze")
    obs = point.reset(jax.random.split(jax.random.PRNGKey(42), B)).obs
    np.testing.assert_array_equal(jax.vmap(point.env.body_motion)(obs), np.zeros((B, 2)))


@pytest.mark.parametrize("case", ANTS)
def test_standing_ant_is_never_flagged(harness, case):
    h = harness(case)
    for seed in (33, 34):  # 8 envs from the default reset, zero actions for 50 steps
        state = h.reset(jax.random.split(jax.random.PRNGKey(seed), B))
        states = rollout(h, state, lambda t, k: jnp.zeros((B, 8)), 50, jax.random.PRNGKey(35))
        unhealthy = np.array([np.asarray(s.metrics["unhealthy"]) for s in states])
        done = np.array([np.asarray(s.done) for s in states])
        assert not unhealthy.any() and not done.any()
        z = np.array([np.asarray(s.pipeline_state.q[:, 2]) for s in states])
        assert z.min() > 0.3 and z.max() < 0.7  # on its feet, far inside the healthy range


def test_no_termination_flags_unhealthy_but_never_done(harness):
    h = harness("free_ant_old")
    assert not h.env.terminate_when_unhealthy
    state = h.reset(jax.random.split(jax.random.PRNGKey(36), B))
    flipped = _set_pose(state, UPSIDE_DOWN, h.env.sys.init_q[7:])
    states = rollout(h, flipped, lambda t, k: jnp.zeros((B, 8)), 3, jax.random.PRNGKey(37))[1:]
    for s in states:
        np.testing.assert_array_equal(s.metrics["unhealthy"], 1)
        np.testing.assert_array_equal(s.done, 0)


def test_joint_reset_noise_keeps_torso_height_and_orientation(harness):
    h = harness("free_ant")
    init = np.asarray(h.env.sys.init_q)
    q = np.asarray(h.reset(jax.random.split(jax.random.PRNGKey(38), B)).pipeline_state.q)
    np.testing.assert_array_equal(q[:, 2:7], np.tile(init[2:7], (B, 1)))  # exactly the pose
    noise = q - init
    assert np.all(np.abs(noise) <= h.env._reset_noise + 1e-6)
    assert np.all(np.abs(noise[:, [0, 1, *range(7, 15)]]) > 0)  # x, y and joints are noised


# obs of envs 0 and 1 after 4 steps, recorded with the env of before issue 12 (git 7a09918)
# on CPU: PRNGKey(21) split in 4, actions ±0.8·linspace(-1, 1, 8) alternating in sign.
OLD_OBS_STEP_4 = np.array([
    [-0.0336762, 0.256969, 0.610889, 0.995327, -0.0283935, -0.0898997, 0.020903, -0.203257,
     0.832882, 0.173323, -0.69016, 0.351558, -0.70532, -0.49406, 0.757262, 0.170658, 0.105288,
     0.0275502, -0.489169, 0.668422, -0.148349, 0.250265, 0.107371, -0.000179772, -0.354783,
     -0.320718, -6.21522, 3.1418, 0.650342],
    [-0.254768, 0.350382, 0.806817, 0.975912, -0.0995143, -0.178633, -0.07605, -0.316441,
     0.921368, -0.0152269, -0.692276, 0.396558, -0.592119, -0.473886, 0.766168, -1.03131,
     0.980065, 1.11286, -1.01459, -1.7811, 0.183205, 0.271674, 0.335489, -0.0994871, -0.366221,
     -0.705808, -0.748979, 0.520032, 0.655373],
])


def test_old_behaviour_switch_reproduces_old_env(harness):
    h = harness("free_ant_old")
    env = h.env
    keys = jax.random.split(jax.random.PRNGKey(21), B)

    def old_initial_q_qd(key):  # free_ant.py's reset before issue 12, verbatim
        key_q, key_qd = jax.random.split(key)
        noise = 0.1
        q = env.sys.init_q + jax.random.uniform(key_q, (env.sys.nq,), minval=-noise,
                                                maxval=noise)
        q = q.at[3:7].set(q[3:7] / jnp.linalg.norm(q[3:7]))
        qd = noise * jax.random.normal(key_qd, (env.sys.nv,))
        return q, qd

    state = h.reset(keys)
    q, qd = jax.jit(jax.vmap(lambda k: old_initial_q_qd(jax.random.split(k)[0])))(keys)
    np.testing.assert_array_equal(state.pipeline_state.q, q)  # the same draws, bit for bit
    np.testing.assert_array_equal(state.pipeline_state.qd, qd)
    base_action = jnp.tile(jnp.linspace(-1, 1, 8), (B, 1)) * 0.8
    states = rollout(h, state, lambda t, k: base_action * (-1) ** t, 4, jax.random.PRNGKey(0))
    assert all(np.all(np.asarray(s.done) == 0) for s in states)
    np.testing.assert_allclose(states[-1].obs[:2], OLD_OBS_STEP_4, rtol=1e-5, atol=2e-5)


# --- walls hold ---------------------------------------------------------------------------------


def _min_wall_distance(env, xy: np.ndarray) -> np.ndarray:
    """Distance (N,) of xy points (N, 2) to the nearest wall box (0 if inside one)."""
    centres, halves = base.wall_boxes(env.sys.mj_model)
    outside = np.maximum(np.abs(xy[:, None] - centres[None]) - halves[None], 0.0)
    return np.linalg.norm(outside, axis=-1).min(axis=1)


def test_point_maze_scripted_pushes_never_enter_walls(harness):
    h = harness("point_maze")
    # (start xy, direction) pairs driving straight at each inner wall (and an outer one).
    pushes = [
        ((0.0, 0.0), (0.0, 1.0)),  # up into the inner top wall's lower face (y = 1)
        ((0.0, 0.0), (-1.0, 0.0)),  # left into the inner left wall (x = -1)
        ((0.0, 0.0), (0.0, -1.0)),  # down into the inner bottom wall (y = -1)
        ((0.0, 4.0), (0.0, -1.0)),  # down into the inner top wall's upper face (y = 3)
        ((-4.0, 0.0), (1.0, 0.0)),  # right into the inner left wall's outer face (x = -3)
        ((4.0, -2.0), (-1.0, 0.0)),  # left into the inner bottom wall's end (x = 3)
        ((0.0, -4.0), (0.6, 1.0)),  # up-right into the inner bottom wall's underside
        ((4.0, 4.0), (1.0, 1.0)),  # into the outer top-right corner
    ]
    for chunk in range(0, len(pushes), B):
        starts = jnp.array([p[0] for p in pushes[chunk:chunk + B]])
        dirs = jnp.array([p[1] for p in pushes[chunk:chunk + B]])
        state = h.start_at(jax.random.PRNGKey(6), starts, jnp.zeros((B, 2)))
        states = rollout(h, state, lambda t, k, d=dirs: d, 40, jax.random.PRNGKey(7))
        xy = np.concatenate([np.asarray(s.pipeline_state.q[:, :2]) for s in states])
        assert np.all(_min_wall_distance(h.env, xy) > 0.0)  # centre never inside a wall
        assert np.all(np.asarray(jax.vmap(h.env.is_feasible)(jnp.asarray(xy))))
        # ... and the mass really was pressed against the wall (radius 0.2).
        assert np.all(_min_wall_distance(h.env, xy[-B:]) < 0.25)


@pytest.mark.parametrize("case", ["point_2d", "point_3d"])
def test_point_nd_never_leaves_feasible_set(harness, case):
    h = harness(case)
    n = h.env.goal_size
    half = np.asarray(h.env._half)

    def actions(t, key):
        k1, k2 = jax.random.split(key)
        extreme = jnp.sign(jax.random.normal(k1, (B, n)))
        uniform = jax.random.uniform(k2, (B, n), minval=-1, maxval=1)
        mixed = jnp.where(t % 20 < 10, extreme, uniform)
        return mixed.at[0].set(1.0).at[1].set(-1.0)  # two envs push into a corner for good

    state = h.reset(jax.random.split(jax.random.PRNGKey(8), B))
    states = rollout(h, state, actions, 120, jax.random.PRNGKey(9))
    q = np.stack([np.asarray(s.pipeline_state.q) for s in states])  # (T+1, B, n)
    assert np.all(np.abs(q) <= half)  # strict: physics, not clipping, keeps it in F
    assert np.all(np.abs(q[-1, :2]) > half - 0.1)  # the pushed envs did reach their corners


def test_ant_pushed_at_walls_stays_out(harness):
    h = harness("ant_maze")
    # Torso 1.5 from a wall face, thrown at it at 8 m/s, then random actions.
    starts = jnp.array([[0.0, 2.5], [-2.5, 0.0], [13.0, 8.0], [18.5, 18.5]])
    vels = jnp.array([[0.0, 8.0], [-8.0, 0.0], [-8.0, 0.0], [6.0, 6.0]])
    state = h.start_at(jax.random.PRNGKey(10), starts, vels)
    states = rollout(h, state, lambda t, k: jax.random.uniform(k, (B, 8), minval=-1, maxval=1),
                     30, jax.random.PRNGKey(11))
    xy = np.concatenate([np.asarray(s.pipeline_state.q[:, :2]) for s in states[1:]])
    # Never inside; the 0.25 torso sphere gives a little (soft contact) but not much.
    assert np.all(_min_wall_distance(h.env, xy) > 0.15)
    assert np.all(np.isfinite(np.asarray(states[-1].obs)))


# --- feasibility --------------------------------------------------------------------------------

INFEASIBLE = {
    "ant_maze": [(4.0, 8.0), (-8.0, 8.0), (8.0, -6.0), (30.0, 0.0), (0.0, 3.8), (12.2, 8.0)],
    "free_ant": [(6.0, 0.0), (0.0, -5.5)],
    "point_maze": [(2.0, 2.0), (-2.0, 0.0), (0.0, -2.0), (6.0, 0.0), (0.0, 5.5), (4.5, 2.0)],
    "point_2d": [(0.0, 1.5), (5.5, 0.0)],
    "point_3d": [(0.0, 0.0, 0.4), (0.0, -1.2, 0.0)],
}
NUM_EVAL_GOALS = {"ant_maze": 112, "free_ant": 100, "point_maze": 68, "point_2d": 20,
                  "point_3d": 40}


@pytest.mark.parametrize("case", list(CASES))
def test_targets_and_eval_goals_feasible(harness, case):
    h = harness(case)
    env = h.env
    feasible = jax.jit(jax.vmap(env.is_feasible))
    targets = jax.jit(jax.vmap(env.sample_target))(jax.random.split(jax.random.PRNGKey(12), 512))
    assert np.all(np.asarray(feasible(targets)))
    assert np.asarray(targets).std(axis=0).min() > 0.05  # spread over the region, not a point
    reset_targets = h.reset(jax.random.split(jax.random.PRNGKey(13), B)).info["target"]
    assert np.all(np.asarray(feasible(reset_targets)))
    goals = env.eval_goals()
    assert goals.shape == (NUM_EVAL_GOALS[case], env.goal_size)
    assert np.all(np.asarray(feasible(jnp.asarray(goals))))
    assert not np.any(np.asarray(feasible(jnp.asarray(INFEASIBLE[case]))))


def test_maze_targets_avoid_walls(harness):
    for case, margin in (("ant_maze", 0.5), ("point_maze", 0.0)):
        env = harness(case).env
        keys = jax.random.split(jax.random.PRNGKey(14), 2048)
        targets = np.asarray(jax.jit(jax.vmap(env.sample_target))(keys))
        assert np.all(_min_wall_distance(env, targets) >= margin - 1e-5)


def test_ant_maze_walls_are_the_layout():
    from envs.ant_maze import LAYOUT, merge_blocks

    rects = merge_blocks(LAYOUT)
    covered = np.zeros((5, 5), int)
    for i0, i1, j0, j1 in rects:
        covered[i0:i1 + 1, j0:j1 + 1] += 1
    blocks = np.array([[c == 1 for c in row] for row in LAYOUT])
    assert blocks.sum() == 18 and len(rects) == 5
    np.testing.assert_array_equal(covered, blocks.astype(int))  # disjoint, exact union


# --- registry -----------------------------------------------------------------------------------


def test_names():
    assert envs.names() == ["ant_maze", "free_ant", "point_maze", "point_nd"]


@pytest.mark.parametrize("name, overrides, message", [
    ("foo", {}, "unknown env 'foo'; known: ant_maze, free_ant, point_maze, point_nd"),
    ("point_maze", {"n_dims": 3}, "unknown override 'n_dims' for env 'point_maze'; allowed:"),
    ("point_nd", {"n_dims": 1}, "n_dims=1 is out of range; allowed: an integer >= 2"),
    ("point_nd", {"n_dims": 2.5}, "n_dims=2.5 is out of range"),
    ("free_ant", {"episode_length": 0}, "episode_length=0 is out of range"),
    ("ant_maze", {"wall_colliders": "legs"}, "allowed: torso, torso_feet"),
    ("ant_maze", {"max_contacts": 3}, "allowed: 0 (no culling) or an integer >= 5"),
    ("point_maze", {"goal_threshold": -1.0}, "goal_threshold=-1.0 is out of range"),
    ("free_ant", {"reset_noise_on": "torso"}, "reset_noise_on='torso' is not allowed; "
     "allowed: joints, all"),
    ("ant_maze", {"reset_noise_on": 1}, "allowed: joints, all"),
    ("free_ant", {"terminate_when_unhealthy": "yes"}, "allowed: true, false, 1, 0"),
    ("ant_maze", {"terminate_when_unhealthy": 2}, "terminate_when_unhealthy=2 is not allowed"),
    ("free_ant", {"healthy_z_min": -0.1}, "healthy_z_min=-0.1 is out of range"),
    ("ant_maze", {"healthy_z_max": "high"}, "healthy_z_max='high' is out of range"),
    ("free_ant", {"healthy_z_min": 1.5, "healthy_z_max": 1.0},
     "healthy_z_min=1.5 must be below healthy_z_max=1.0"),
    ("point_maze", {"terminate_when_unhealthy": True}, "unknown override"),
])
def test_bad_input_is_one_line_value_error(name, overrides, message):
    with pytest.raises(ValueError) as err:
        envs.make(name, **overrides)
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("value, expected", [(True, True), (0, False), (1, True),
                                             ("false", False), ("True", True)])
def test_terminate_switch_accepts_cli_values(value, expected):
    env = envs.make("free_ant", terminate_when_unhealthy=value, healthy_z_min=0, healthy_z_max=3)
    assert env.terminate_when_unhealthy is expected
    assert env.healthy_z_range == (0.0, 3.0)


def test_overrides_reach_the_env():
    env = envs.make("point_nd", n_dims=4, episode_length=50)
    assert (env.goal_size, env.action_size, env.observation_size) == (4, 4, 8)
    assert env.episode_length == 50
    np.testing.assert_allclose(env.goal_threshold, 0.3 * np.sqrt(2.0))


def test_register_env_adds_a_goal_env_and_refuses_others():
    from envs.point_nd import PointND  # noqa: PLC0415

    class ShortPointND(PointND):
        def __init__(self, n_dims: int = 2, episode_length: int = 20):
            super().__init__(n_dims=n_dims, episode_length=episode_length)

    envs.register_env("point_nd_short", ShortPointND)
    try:
        assert "point_nd_short" in envs.names()
        assert envs.make("point_nd_short").episode_length == 20
        assert envs.make("point_nd_short", n_dims=3).goal_size == 3
        with pytest.raises(ValueError, match="already registered"):
            envs.register_env("point_nd_short", ShortPointND)
        with pytest.raises(ValueError, match="is not a GoalEnv subclass"):
            envs.register_env("not_an_env", dict)
    finally:
        del envs.ENVS["point_nd_short"]
