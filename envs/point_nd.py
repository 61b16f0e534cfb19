"""`point_nd`: GoalGAN's N-dimensional point mass in a thin feasible box (paper D.1).

`envs.make('point_nd', n_dims=N)`, N >= 2. The full space is [-5, 5]^N; the mass can only
move in the feasible set F = [-5, 5] × [-1, 1] × [-0.3, 0.3]^(N-2) (20% of the plane for
N = 2). The physics enforces F with slide-joint limits — no clipping after the fact.

Model (built here, N is a parameter): dims 0, 1 are x / y slide joints of one body (a sphere
that collides with nothing); each further dim is a z slide joint of its own body, so every
dof has its own unit mass and the mass matrix is the identity. No gravity. Each dof has a
dead-beat velocity servo as in point_maze (force = kv (v_max u − qdot), kv = mass / timestep).
Joint limits are soft in MuJoCo (a pushed limit gives a little); they act from
`LIMIT_MARGIN` = 0.06 inside F, so a mass pushed at full speed stops ≈ 0.02 inside F and
rests ≈ 0.05 inside it (tests/test_envs.py checks that F is never left).

Action (N,) in [-1, 1] = velocity / v_max, v_max = 2 per second; env step 5 × 0.02 s, so at
most 0.2 per step and dim. Observation (2N,) = [position, velocity]; φ(s) = position (N,).

Task: start at the origin (GoalGAN's point env resets to 0) plus U(-0.1, 0.1) per dim;
target uniform over F; success within δ = 0.3·√N/√2 (GoalGAN's and the paper's ε_N).
Horizon 100 (GoalGAN: 200 with acceleration control): the farthest target is ≈ 5.1 + away,
≥ 26 steps at full speed, so 100 steps leave ~4× slack.
Eval goals: cell centres of a grid over F with 1 × 1 cells in (x, y) (10 × 2) and 2 cells of
0.3 per further dim, K = 20 · 2^(N-2).
"""

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

from envs import base

MASS = 1.0
TIMESTEP = 0.02
V_MAX = 2.0
LIMIT_MARGIN = 0.06  # limits act from 0.06 inside F; a full-speed hit stops ~0.02 inside


def feasible_half_widths(n_dims: int) -> np.ndarray:
    """Half widths (N,) of F: 5, 1, then 0.3 per further dim."""
    return np.array([5.0, 1.0] + [0.3] * (n_dims - 2), np.float32)


def point_nd_xml(n_dims: int) -> ET.Element:
    """MJCF of the N-dim velocity-controlled point mass with joint limits at F."""
    half = feasible_half_widths(n_dims)
    kv = MASS / TIMESTEP
    root = ET.Element("mujoco", model=f"point_{n_dims}d")
    option = ET.SubElement(root, "option", timestep=str(TIMESTEP), gravity="0 0 0",
                           solver="Newton", iterations="2", ls_iterations="4")
    ET.SubElement(option, "flag", eulerdamp="disable")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="0", conaffinity="0")
    ET.SubElement(default, "joint", armature="0", damping="0", limited="true",
                  margin=str(LIMIT_MARGIN))
    world = ET.SubElement(root, "worldbody")
    actuator = ET.SubElement(root, "actuator")
    point = ET.SubElement(world, "body", name="point")
    ET.SubElement(point, "geom", name="point_geom", type="sphere", size="0.1", mass=str(MASS))
    for d in range(n_dims):
        if d < 2:
            body, axis = point, ("1 0 0", "0 1 0")[d]
        else:
            body = ET.SubElement(world, "body", name=f"dim_{d}")
            ET.SubElement(body, "inertial", pos="0 0 0", mass=str(MASS), diaginertia="1 1 1")
            axis = "0 0 1"
        ET.SubElement(body, "joint", name=f"q{d}", type="slide", axis=axis,
                      range=f"{-half[d]} {half[d]}")
        ET.SubElement(actuator, "general", joint=f"q{d}", ctrllimited="true", ctrlrange="-1 1",
                      gainprm=str(kv * V_MAX), biastype="affine", biasprm=f"0 0 {-kv}")
    return root


class PointND(base.GoalEnv):
    """Overrides: n_dims, episode_length, goal_threshold, reset_noise."""

    name = "point_nd"

    def __init__(self, n_dims: int = 2, episode_length: int = 100,
                 goal_threshold: float | None = None, reset_noise: float = 0.1):
        base.check_range(self.name, "n_dims", n_dims, 2, integer=True)
        base.check_range(self.name, "episode_length", episode_length, 1, integer=True)
        if goal_threshold is None:
            goal_threshold = 0.3 * np.sqrt(n_dims) / np.sqrt(2.0)
        base.check_range(self.name, "goal_threshold", goal_threshold, 1e-6)
        self._reset_noise = base.check_range(self.name, "reset_noise", reset_noise, 0.0, 0.3)
        self._half = feasible_half_widths(n_dims)
        sys = base.load_system(point_nd_xml(n_dims))
        super().__init__(sys, n_frames=5, episode_length=episode_length,
                         goal_threshold=goal_threshold, goal_size=n_dims)

    @property
    def n_dims(self) -> int:
        return self._goal_size

    def _initial_q_qd(self, key):
        noise = self._reset_noise
        q = jax.random.uniform(key, (self.n_dims,), minval=-noise, maxval=noise)
        return q, jnp.zeros(self.n_dims)

    def _observe(self, pipeline_state):
        return jnp.concatenate([pipeline_state.q, pipeline_state.qd])

    def _phi(self, pipeline_state):
        return pipeline_state.q

    def sample_target(self, key):
        half = jnp.asarray(self._half)
        return jax.random.uniform(key, (self.n_dims,), minval=-half, maxval=half)

    def goal_bounds(self):
        half = np.asarray(self._half, np.float32)
        return -half, half

    def eval_goals(self) -> np.ndarray:
        cell = np.array([1.0, 1.0] + [0.3] * (self.n_dims - 2))
        return base.grid_centres(-self._half, self._half, cell)

    def is_feasible(self, goal):
        return jnp.all(jnp.abs(goal) <= jnp.asarray(self._half) + base.FEASIBLE_TOL)
