"""`point_maze`: GoalGAN's multi-path point-mass maze (paper D.1), velocity-controlled.

Model (assets/point_maze.xml): free area [-5, 5]² inside 2-thick outer walls; inner walls
[-3, 7] × [1, 3], [-3, -1] × [-3, 3], [-3, 3] × [-3, -1] (GoalGAN's maze_id 11 rectangles);
a sphere of radius 0.2 on x / y slide joints; MJX sphere–box contacts (frictionless).

Action (2,) in [-1, 1]: the commanded velocity / v_max, v_max = 3 per second, tracked by
dead-beat velocity servos; an env step is 5 substeps of 0.02 s = 0.1 s, so at most 0.3 per
step. Observation (4,) = [x, y, vx, vy]; φ(s) = (x, y).

Task: start at the origin, in the pocket between the inner walls (GoalGAN's point env resets
to qpos = 0), plus U(-0.1, 0.1) noise; target uniform over the free space (margin 0: the
sphere's centre gets within its radius 0.2 < δ of any free point). δ = 0.5: the paper sets
the point maze up "similar to the Ant Maze" (GoalGAN used 0.3; override `goal_threshold`).
Horizon 200: the farthest free point, (4, 4) at the top corridor's dead end, is ≈ 32 away
along the corridors from the start (≥ 107 steps at full speed); 200 steps leave ~1.9×
slack. GoalGAN used 500 steps with acceleration control, which is slower to cover ground.
Eval goals: centres of the 1 × 1 cells of a 10 × 10 grid over [-5, 5]² lying in free space.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs import base, geodesic

FREE_LOW, FREE_HIGH = -5.0, 5.0
EVAL_CELL = 1.0
GEODESIC_CELL = 0.5  # corridors and walls are 2 wide: 4 cells across each


class PointMaze(base.GoalEnv):
    """Overrides: episode_length, goal_threshold, reset_noise."""

    name = "point_maze"

    def __init__(self, episode_length: int = 200, goal_threshold: float = 0.5,
                 reset_noise: float = 0.1):
        base.check_range(self.name, "episode_length", episode_length, 1, integer=True)
        base.check_range(self.name, "goal_threshold", goal_threshold, 1e-6)
        self._reset_noise = base.check_range(self.name, "reset_noise", reset_noise, 0.0, 0.5)
        sys = base.load_system(self._model_xml())
        super().__init__(sys, n_frames=5, episode_length=episode_length,
                         goal_threshold=goal_threshold, goal_size=2)
        centres, halves = base.wall_boxes(self.sys.mj_model)
        self._wall_centres, self._wall_halves = jnp.asarray(centres), jnp.asarray(halves)

    def _model_xml(self):
        """The MJCF tree (walls are the box geoms named wall*); a subclass may build its own
        maze by editing it (docs/EXTENDING.md)."""
        return base.read_asset("point_maze.xml")

    def _initial_q_qd(self, key):
        noise = self._reset_noise
        q = jax.random.uniform(key, (2,), minval=-noise, maxval=noise)
        return q, jnp.zeros(2)

    def _observe(self, pipeline_state):
        return jnp.concatenate([pipeline_state.q, pipeline_state.qd])

    def _phi(self, pipeline_state):
        return pipeline_state.q[:2]

    def sample_target(self, key):
        return base.sample_by_rejection(key, [FREE_LOW] * 2, [FREE_HIGH] * 2, self.is_feasible,
                                        fallback=jnp.zeros(2))

    def goal_bounds(self):
        return np.full(2, FREE_LOW, np.float32), np.full(2, FREE_HIGH, np.float32)

    def eval_goals(self) -> np.ndarray:
        cells = base.grid_centres([FREE_LOW] * 2, [FREE_HIGH] * 2, [EVAL_CELL] * 2)
        keep = np.asarray(jax.vmap(self.is_feasible)(jnp.asarray(cells)))
        return cells[keep]

    def is_feasible(self, goal):
        return base.in_free_space(goal, FREE_LOW, FREE_HIGH, self._wall_centres,
                                  self._wall_halves, margin=0.0)

    @functools.cache  # noqa: B019 (one table per env instance, built on first use)
    def geodesic_table(self):
        return geodesic.build([FREE_LOW] * 2, [FREE_HIGH] * 2, GEODESIC_CELL,
                              np.asarray(self._wall_centres), np.asarray(self._wall_halves))
