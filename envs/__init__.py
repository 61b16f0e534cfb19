"""Goal-conditioned MJX environments: `make(name, **overrides) -> GoalEnv`, `names()`.

The contract every env follows is in envs/base.py; the choices (layouts, horizons, δ, start
and target distributions, solver settings) and their sources are in docs/ENVIRONMENTS.md.
"""

import contextlib
import inspect
import io
import warnings

# mujoco.mjx prints "Failed to import warp" to stdout on import when the optional Warp backend
# is absent; these envs use MJX's JAX backend, so keep that line off every run's output.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401

from envs.ant_maze import AntMaze
from envs.base import GoalEnv
from envs.free_ant import FreeAnt
from envs.point_maze import PointMaze
from envs.point_nd import PointND

# brax warns that its systems are "not actively being maintained" each time a model is loaded
# (every env built, every `make train`); these envs use only its MJCF loader and PipelineEnv on
# MJX, so that line says nothing to a user here. Only that one message is filtered.
warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not",
                        category=UserWarning)

ENVS: dict[str, type[GoalEnv]] = {
    "ant_maze": AntMaze,
    "free_ant": FreeAnt,
    "point_maze": PointMaze,
    "point_nd": PointND,
}

__all__ = ["ENVS", "GoalEnv", "make", "names", "overrides_of", "register_env"]


def register_env(name: str, env_class: type[GoalEnv], *, overwrite: bool = False):
    """Add a `GoalEnv` subclass under `name` (so `--env NAME` and `make(name)` find it); its
    constructor's keyword arguments become the env's `--env-kwargs` overrides."""
    if not (isinstance(env_class, type) and issubclass(env_class, GoalEnv)):
        raise ValueError(f"env {name!r}: {env_class!r} is not a GoalEnv subclass (envs/base.py)")
    if name in ENVS and not overwrite:
        raise ValueError(f"env {name!r} is already registered")
    ENVS[name] = env_class
    return env_class


def names() -> list[str]:
    """Registered env names, sorted."""
    return sorted(ENVS)


def overrides_of(name: str) -> dict[str, object]:
    """The overrides `make(name, ...)` accepts, with their defaults."""
    _check_name(name)
    params = inspect.signature(ENVS[name].__init__).parameters
    return {k: p.default for k, p in params.items() if k != "self"}


def make(name: str, **overrides) -> GoalEnv:
    """Build env `name` with constructor overrides (e.g. episode_length=200, n_dims=3).

    Raises ValueError (one line, naming what is allowed) for an unknown name, an unknown
    override or an out-of-range value.
    """
    allowed = overrides_of(name)
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f"unknown override {unknown[0]!r} for env {name!r}; "
                         f"allowed: {', '.join(allowed)}")
    return ENVS[name](**overrides)


def _check_name(name: str) -> None:
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; known: {', '.join(names())}")
