"""`free_ant`: brax's quadruped ant on an open floor; reach any torso (x, y) in [-5, 5]².

The ant (assets/ant.xml) is brax's: 8 hinge actuators with gear 150, dt = 5 frames × 0.01 s
= 0.05 s per env step, MJX Newton solver with 1 iteration and 4 line-search iterations —
except that its torso also collides with the floor, so that an ant that flips over lies on
its back rather than falling through the floor (with termination off it stays there).
`AntMaze` (ant_maze.py) reuses everything here but the model and the goal region.

Observation (29,) = [qpos (15,), qvel (14,)]: torso x, y, z, torso quaternion (w, x, y, z),
8 joint angles, then torso linear and angular velocity and 8 joint velocities. Unlike brax's
`ant` it keeps the torso x, y (= φ(s)), and it has no contact forces.
φ(s) = torso (x, y) = qpos[:2] (the torso's free joint sits at its centre).

Start (`reset_noise` r, default 0.1; `reset_noise_on`): the standing pose (torso at
(0, 0, 0.55), upright) plus U(-r, r) on torso x, y and the 8 joint angles ("joints", the
default: torso height and orientation exactly the pose), or on every qpos entry with the
quaternion renormalised ("all": brax's reset noise, the env before issue 12, same draws);
every qvel entry r·N(0, 1) in both modes. Brax's noise tilts / lowers the torso and pushes
feet into the floor: 14% of envs flip within 50 steps under zero actions, 0% with "joints".

Health and termination: the ant is unhealthy when its torso's up axis points down
(up_z = 1 − 2(qx² + qy²) < 0, from qpos[3:7] = (w, x, y, z)), when the torso height qpos[2]
leaves [`healthy_z_min`, `healthy_z_max`] (default 0.2, 2.0; measured values below), or when
the state is not finite. `metrics['unhealthy']` reports it every step. With
`terminate_when_unhealthy` (default True) `done` latches to 1 from the first unhealthy step
(base.GoalEnv.step); with it off, `done` is always 0 and a flipped ant keeps its episode.
`terminate_when_unhealthy=False, reset_noise_on="all", reset_noise=0.1` is the old env.
"""

import jax
import jax.numpy as jnp
import numpy as np

from envs import base

# Paper D.1: the goal space of Free Ant is the square [-5, 5]², success within ε = 0.5.
GOAL_LOW, GOAL_HIGH = -5.0, 5.0
# Eval goals: centres of the 10 × 10 grid of 1 × 1 cells tiling [-5, 5]².
EVAL_CELL = 1.0
RESET_NOISE_ON = ("joints", "all")
# U(-0.1, 0.1) on torso x, y and the joints ("joints") flips no env under zero actions and
# 0.6% of envs within 50 steps under N(0, 0.2²) actions, against 14% / 17% for brax's noise
# on every qpos entry ("all"); 0.05 is no better (docs/ENVIRONMENTS.md has the table).
DEFAULT_RESET_NOISE = 0.1
# Torso height z = qpos[2] (CPU, 256 envs × 500 steps from the default reset): standing under
# zero actions 0.36-0.58; walking under N(0, 0.2²) actions 0.33-1.16 while upright (4% of
# envs go above brax's 1.0 at some step: short hops, not falls); on its back the torso sphere
# rests on the floor at z ≈ 0.25 (0.21-0.25 in contact), which z alone cannot tell from an
# ant on its belly — the up-axis test does that. Uniform random actions throw upright ants up
# to z ≈ 3. So z_min = 0.2 (brax's) is a backstop that no state here reached, and z_max is
# 2.0 rather than brax's 1.0, so that a walking ant's hops are never flagged.
HEALTHY_Z_RANGE = (0.2, 2.0)


class FreeAnt(base.GoalEnv):
    """The ant with no walls. Overrides: episode_length, goal_threshold, reset_noise,
    reset_noise_on, terminate_when_unhealthy, healthy_z_min, healthy_z_max."""

    name = "free_ant"

    def __init__(self, episode_length: int = 500, goal_threshold: float = 0.5,
                 reset_noise: float = DEFAULT_RESET_NOISE, reset_noise_on: str = "joints",
                 terminate_when_unhealthy: bool = True,
                 healthy_z_min: float = HEALTHY_Z_RANGE[0],
                 healthy_z_max: float = HEALTHY_Z_RANGE[1]):
        base.check_range(self.name, "episode_length", episode_length, 1, integer=True)
        base.check_range(self.name, "goal_threshold", goal_threshold, 1e-6)
        self._reset_noise = base.check_range(self.name, "reset_noise", reset_noise, 0.0, 1.0)
        if reset_noise_on not in RESET_NOISE_ON:
            raise ValueError(f"{self.name}: reset_noise_on={reset_noise_on!r} is not allowed; "
                             f"allowed: {', '.join(RESET_NOISE_ON)}")
        self._reset_noise_on = reset_noise_on
        terminate = base.check_bool(self.name, "terminate_when_unhealthy",
                                    terminate_when_unhealthy)
        z_min = float(base.check_range(self.name, "healthy_z_min", healthy_z_min, 0.0, 5.0))
        z_max = float(base.check_range(self.name, "healthy_z_max", healthy_z_max, 0.0, 5.0))
        if not z_min < z_max:
            raise ValueError(f"{self.name}: healthy_z_min={healthy_z_min!r} must be below "
                             f"healthy_z_max={healthy_z_max!r}")
        self._healthy_z_range = (z_min, z_max)
        sys = base.load_system(self._model_xml())
        super().__init__(sys, n_frames=5, episode_length=episode_length,
                         goal_threshold=goal_threshold, goal_size=2,
                         terminate_when_unhealthy=terminate)

    @property
    def healthy_z_range(self) -> tuple[float, float]:
        return self._healthy_z_range

    def _model_xml(self):
        """MJCF root of the model; AntMaze adds its walls here."""
        return base.read_asset("ant.xml")

    # --- dynamics side ------------------------------------------------------------------------

    def _initial_q_qd(self, key):
        key_q, key_qd = jax.random.split(key)
        noise = self._reset_noise
        # The same draws in both modes; "joints" zeroes those of torso z and the quaternion.
        dq = jax.random.uniform(key_q, (self.sys.nq,), minval=-noise, maxval=noise)
        if self._reset_noise_on == "all":  # brax's reset noise (the env before issue 12)
            q = self.sys.init_q + dq
            q = q.at[3:7].set(q[3:7] / jnp.linalg.norm(q[3:7]))
        else:  # "joints": torso x, y and the 8 joint angles; z, quaternion exactly the pose
            q = self.sys.init_q + dq.at[2:7].set(0.0)
        qd = noise * jax.random.normal(key_qd, (self.sys.nv,))
        return q, qd

    def _health_conditions(self, q):
        """bool (3,) of qpos (15,): base.FALL_CAUSES — up axis down, torso too low, too high."""
        _, qx, qy, _ = q[3], q[4], q[5], q[6]
        up_z = 1.0 - 2.0 * (qx * qx + qy * qy)  # world z of the torso's local z axis
        z_min, z_max = self._healthy_z_range
        return jnp.stack([up_z < 0.0, q[2] < z_min, q[2] > z_max])

    def _unhealthy(self, pipeline_state):
        q = pipeline_state.q
        finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(pipeline_state.qd))  # diverged
        return jnp.any(self._health_conditions(q)) | ~finite

    def fall_causes(self, obs):
        return self._health_conditions(obs[:self.sys.nq])  # obs = [qpos, qvel]

    def body_motion(self, obs):
        # obs = [qpos (15), qvel (14)]; the free joint's qvel is the torso's linear velocity
        # in the world frame, then its angular velocity in its own frame (MuJoCo's convention),
        # so ω_x, ω_y are roll and pitch whatever the heading.
        qvel = obs[self.sys.nq:]
        return jnp.stack([jnp.square(qvel[2]), jnp.square(qvel[3]) + jnp.square(qvel[4])])

    def _observe(self, pipeline_state):
        return jnp.concatenate([pipeline_state.q, pipeline_state.qd])

    def _phi(self, pipeline_state):
        return pipeline_state.q[:2]

    # --- task side ----------------------------------------------------------------------------

    def sample_target(self, key):
        return jax.random.uniform(key, (2,), minval=GOAL_LOW, maxval=GOAL_HIGH)

    def goal_bounds(self):
        return np.full(2, GOAL_LOW, np.float32), np.full(2, GOAL_HIGH, np.float32)

    def eval_goals(self) -> np.ndarray:
        return base.grid_centres([GOAL_LOW] * 2, [GOAL_HIGH] * 2, [EVAL_CELL] * 2)

    def is_feasible(self, goal):
        tol = base.FEASIBLE_TOL
        return jnp.all((goal >= GOAL_LOW - tol) & (goal <= GOAL_HIGH + tol))
