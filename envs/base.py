"""The goal-conditioned env contract (DESIGN.md §3) and the helpers the four envs share.

A `GoalEnv` is a brax `PipelineEnv` on the `mjx` backend, unbatched and pure:

- `reset(key) -> State` draws the start state s_0 and the task's target g* = `sample_target`;
- `step(State, action (A,)) -> State` steps the physics `n_frames` times;
- `achieved_goal(state) -> (G,)` is the paper's φ(s).

`state.info` holds (fixed keys, fixed shapes, identical after reset and step):

    target      (G,)  g*, the task's terminal goal; it enters neither the dynamics nor the
                      observation, so a caller may replace it after `reset` (the trainer does,
                      to evaluate on `eval_goals()`).
    start       (G,)  φ(s_0), the task's original anti-goal ḡ*.
    steps       ()    int32, env steps since reset.
    truncation  ()    1.0 from the step on which `steps` reaches `episode_length` (as brax's
                      EpisodeWrapper), else 0.0. It is a time limit, never a terminal.

`state.metrics` holds `success` (1.0 if ‖φ(s) − g*‖ ≤ δ), `distance` (‖φ(s) − g*‖) and
`unhealthy` (1.0 if the current physics state fails the env's health check `_unhealthy`,
whether or not termination is on; always 0 for envs without one — the point masses);
`state.reward` is `success` (the trainer computes its own rewards, Eq. 2).

`state.done` is 0 after `reset`. With termination on (`terminate_when_unhealthy`, the ants'
default) `step` sets it to 1.0 from the step on which the env first becomes unhealthy and
keeps it at 1.0 (latched) for the rest of the episode, even if the state turns healthy again;
with termination off (and in envs without a health check) it is always 0. There is no
auto-reset: the trainer resets every env at each episode boundary itself (all envs of one
kind share T) and masks the steps after the first done.

Goal-space geometry (walls as axis-aligned boxes in the xy plane, read from the model itself)
lives here too, so that feasibility, target sampling and the pictures all agree with physics.
"""

import abc
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax import base as brax_base
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf

ASSETS = Path(__file__).parent / "assets"

# Tolerance of the feasibility test, so that grid points placed exactly on the boundary of the
# goal region (e.g. eval cells whose centre is exactly `goal_margin` from a wall) count as in.
FEASIBLE_TOL = 1e-5

# The health conditions an env's `fall_causes` reports, in order (the ants': torso up axis
# pointing down, torso height below / above its healthy range). rerl_jax.types.FALL_FIELDS
# names one eval field after each (tests/test_envs.py holds the two lists together).
FALL_CAUSES = ("upside_down", "too_low", "too_high")


class GoalEnv(PipelineEnv, abc.ABC):
    """Base of all envs: reset/step bookkeeping; subclasses give the body and the task."""

    def __init__(
        self,
        sys: brax_base.System,
        *,
        n_frames: int,
        episode_length: int,
        goal_threshold: float,
        goal_size: int,
        terminate_when_unhealthy: bool = False,
    ):
        super().__init__(sys=sys, backend="mjx", n_frames=n_frames)
        self._terminate_when_unhealthy = bool(terminate_when_unhealthy)
        self._episode_length = int(episode_length)
        self._goal_threshold = float(goal_threshold)
        self._goal_size = int(goal_size)

    # --- what a subclass provides -------------------------------------------------------------

    @abc.abstractmethod
    def _initial_q_qd(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Start state: qpos (nq,), qvel (nv,)."""

    @abc.abstractmethod
    def _observe(self, pipeline_state: brax_base.State) -> jax.Array:
        """Observation (O,) of a physics state; never contains goals."""

    @abc.abstractmethod
    def _phi(self, pipeline_state: brax_base.State) -> jax.Array:
        """φ(s) (G,) of a physics state."""

    @abc.abstractmethod
    def sample_target(self, key: jax.Array) -> jax.Array:
        """A target g* (G,) from the task distribution (uniform over the goal region)."""

    @abc.abstractmethod
    def goal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box (lo (G,), hi (G,)) that `sample_target` draws from; the goal region lies in
        it (goal generators, e.g. GoalGAN, map their output into it)."""

    @abc.abstractmethod
    def eval_goals(self) -> np.ndarray:
        """Fixed evaluation goals (K, G): centres of the grid cells that lie in the goal region."""

    @abc.abstractmethod
    def is_feasible(self, goal: jax.Array) -> jax.Array:
        """Whether a goal (G,) lies in the goal region; bool (), pure jnp (jit/vmap-able)."""

    def _unhealthy(self, pipeline_state: brax_base.State) -> jax.Array:
        """bool (): whether a physics state is unhealthy (an ant on its back). Default: never."""
        del pipeline_state
        return jnp.zeros((), bool)

    def fall_causes(self, obs: jax.Array) -> jax.Array:
        """bool (len(FALL_CAUSES),): which health conditions fail in the state whose
        observation is obs (O,), in FALL_CAUSES' order; pure jnp. The eval reads it at an
        episode's first unhealthy state to tell flips from hops. A state that diverged meets
        none of them: `step` replaces it by the last finite one. Default (no health check):
        none."""
        del obs
        return jnp.zeros(len(FALL_CAUSES), bool)

    def body_motion(self, obs: jax.Array) -> jax.Array:
        """float (2,): the squared rates at which the body leaves its gait in the state whose
        observation is obs (O,) — [v_z², ω_x² + ω_y²], the torso's vertical speed (a hop) and
        its roll and pitch rate (a tip) — for PPO's `hp.ppo.hop_cost` and `hp.ppo.tilt_cost`
        (legged_gym's lin_vel_z and ang_vel_xy penalties); pure jnp. Default (a body that
        cannot fall): zeros."""
        del obs
        return jnp.zeros(2)

    def geodesic_table(self):
        """Path lengths through the maze's free space (`envs.geodesic.GeodesicTable`), for
        `rerl.goal_distance = geodesic`; None where the goal space has no walls (there the path
        is the straight line). Default: None."""
        return None

    # --- the contract -------------------------------------------------------------------------

    @property
    def terminate_when_unhealthy(self) -> bool:
        """Whether `done` latches to 1 once the env is unhealthy (else it is always 0)."""
        return self._terminate_when_unhealthy

    @property
    def episode_length(self) -> int:
        return self._episode_length

    @property
    def goal_threshold(self) -> float:
        return self._goal_threshold

    @property
    def goal_size(self) -> int:
        return self._goal_size

    @property
    def observation_size(self) -> int:
        # brax's default runs an eager reset (slow for MJX); every obs here is [qpos, qvel].
        return int(self.sys.nq + self.sys.nv)

    def achieved_goal(self, state: State) -> jax.Array:
        """φ(s) (G,) of an env State."""
        return self._phi(state.pipeline_state)

    def reset(self, key: jax.Array) -> State:
        key_start, key_target = jax.random.split(key)
        q, qd = self._initial_q_qd(key_start)
        pipeline_state = self.pipeline_init(q, qd)
        target = self.sample_target(key_target)
        start = self._phi(pipeline_state)
        success, distance = self._success(start, target)
        info = {
            "target": target,
            "start": start,
            "steps": jnp.zeros((), jnp.int32),
            "truncation": jnp.zeros(()),
        }
        unhealthy = self._unhealthy(pipeline_state).astype(jnp.float32)
        metrics = {"success": success, "distance": distance, "unhealthy": unhealthy}
        return State(pipeline_state, self._observe(pipeline_state), jnp.zeros(()),
                     jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0)
        pipeline_state = self.pipeline_step(state.pipeline_state, action)
        success, distance = self._success(self._phi(pipeline_state), state.info["target"])
        steps = state.info["steps"] + 1
        truncation = (steps >= self._episode_length).astype(jnp.float32)
        info = {**state.info, "steps": steps, "truncation": truncation}
        # Keep metrics that wrappers added (brax's EpisodeWrapper adds 'reward'): the pytree
        # structure of a State must not change across a step.
        unhealthy = self._unhealthy(pipeline_state).astype(jnp.float32)
        metrics = {**state.metrics, "success": success, "distance": distance,
                   "unhealthy": unhealthy}
        if self._terminate_when_unhealthy:
            done = jnp.maximum(state.done, unhealthy)  # latched: stays 1 once set
            # After the terminal the physics is frozen, and a non-finite new state (a diverged
            # solver, flagged unhealthy above) is replaced by the last finite one: nothing reads
            # the steps after a terminal, but NaNs there would reach returns and normalisers.
            finite = jnp.all(jnp.isfinite(pipeline_state.q)) & jnp.all(
                jnp.isfinite(pipeline_state.qd))
            keep = (state.done > 0) | ~finite
            pipeline_state = jax.tree.map(lambda old, new: jnp.where(keep, old, new),
                                          state.pipeline_state, pipeline_state)
            success, distance = self._success(self._phi(pipeline_state), state.info["target"])
        else:
            done = jnp.zeros(())
        return state.replace(pipeline_state=pipeline_state, obs=self._observe(pipeline_state),
                             reward=success, done=done, metrics=metrics, info=info)

    def _success(self, achieved: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
        distance = jnp.linalg.norm(achieved - target)
        return (distance <= self._goal_threshold).astype(jnp.float32), distance


# --- model loading ----------------------------------------------------------------------------


def load_system(root: ET.Element) -> brax_base.System:
    """brax System of an MJCF tree (bodies without joints fused, as brax's own loader does)."""
    return mjcf.loads(ET.tostring(root, encoding="unicode"))


def read_asset(name: str) -> ET.Element:
    return ET.parse(ASSETS / name).getroot()


def check_bool(env: str, name: str, value) -> bool:
    """A switch given as a bool, 0 / 1 or "true" / "false" (any case: env_kwargs from the CLI
    arrive as int or str); raise a one-line ValueError otherwise."""
    if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0"):
        return value.strip().lower() in ("true", "1")
    if isinstance(value, (bool, int, np.bool_, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"{env}: {name}={value!r} is not allowed; allowed: true, false, 1, 0")


def check_range(env: str, name: str, value, low, high=None, integer: bool = False):
    """Raise a one-line ValueError unless low <= value (<= high); returns the value."""
    kind = int if integer else (int, float)
    ok = isinstance(value, kind) and not isinstance(value, bool)
    ok = ok and value >= low and (high is None or value <= high)
    if not ok:
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        what = "an integer" if integer else "a number"
        raise ValueError(f"{env}: {name}={value!r} is out of range; allowed: {what} {allowed}")
    return value


# --- goal-space geometry: walls are axis-aligned boxes in the xy plane --------------------------


def wall_boxes(mj_model: mujoco.MjModel, prefix: str = "wall") -> tuple[np.ndarray, np.ndarray]:
    """xy centres (W, 2) and half sizes (W, 2) of the model's box geoms named `prefix*`.

    Read from the compiled model, so feasibility tests and pictures use the geometry the
    physics collides with. Boxes must be axis-aligned (they are: we build them so).
    """
    ids = [
        i for i in range(mj_model.ngeom)
        if mj_model.geom_type[i] == mujoco.mjtGeom.mjGEOM_BOX
        and mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, i).startswith(prefix)
    ]
    centres = np.array([mj_model.geom_pos[i][:2] for i in ids], np.float32).reshape(-1, 2)
    halves = np.array([mj_model.geom_size[i][:2] for i in ids], np.float32).reshape(-1, 2)
    return centres, halves


def box_distances(point: jax.Array, centres: jax.Array, halves: jax.Array) -> jax.Array:
    """Euclidean distance (W,) from an xy point (2,) to each box (0 inside the box)."""
    outside = jnp.maximum(jnp.abs(point - centres) - halves, 0.0)
    return jnp.linalg.norm(outside, axis=-1)


def inside_boxes(point: jax.Array, centres: jax.Array, halves: jax.Array) -> jax.Array:
    """Whether an xy point (2,) is strictly inside each box (W,)."""
    return jnp.all(jnp.abs(point - centres) < halves, axis=-1)


def in_free_space(goal, lo, hi, centres, halves, margin: float) -> jax.Array:
    """bool (): goal (2,) in [lo, hi]² and at least `margin` away from every wall box.

    With margin 0 this is "not strictly inside a wall" (a point on a wall's face is free).
    """
    in_bounds = jnp.all((goal >= lo - FEASIBLE_TOL) & (goal <= hi + FEASIBLE_TOL))
    if centres.shape[0] == 0:
        return in_bounds
    if margin > 0:
        clear = jnp.all(box_distances(goal, centres, halves) >= margin - FEASIBLE_TOL)
    else:
        clear = ~jnp.any(inside_boxes(goal, centres, halves - FEASIBLE_TOL))
    return in_bounds & clear


def sample_by_rejection(key, lo, hi, is_feasible, fallback, num_candidates: int = 64):
    """Uniform sample over {x in [lo, hi] : is_feasible(x)} with a fixed number of candidates.

    Draws `num_candidates` iid uniform points of the box and keeps the first feasible one:
    exactly uniform over the feasible set given that one is feasible. The goal regions here
    fill ≥ 50% of their box, so all candidates fail with probability < 1e-19; then `fallback`.
    Shapes: lo, hi, fallback (G,) -> (G,).
    """
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    candidates = jax.random.uniform(key, (num_candidates,) + lo.shape, minval=lo, maxval=hi)
    ok = jax.vmap(is_feasible)(candidates)
    first = jnp.argmax(ok)
    return jnp.where(ok[first], candidates[first], jnp.asarray(fallback, jnp.float32))


def grid_centres(lo, hi, cell) -> np.ndarray:
    """Centres (K, G) of a regular grid of cells of side `cell[d]` tiling the box [lo, hi]."""
    lo, hi, cell = (np.asarray(v, np.float64) for v in (lo, hi, cell))
    axes = [np.arange(a + c / 2, b, c) for a, b, c in zip(lo, hi, cell, strict=True)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1).astype(np.float32)
