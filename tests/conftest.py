"""Test session setup: one persistent XLA compilation cache for the whole session.

Most tests build a trainer with `make_train`, whose jitted functions are fresh closures, so jax's
in-memory cache never hits across tests; many of them compile the same programs (the tiny
configs recur across modules). The persistent cache, keyed by the compiled program itself,
compiles each distinct program once per session. It lives in a temporary directory and starts
empty, so a test sees what it would see alone, only sooner.
"""

import jax
import pytest

NAMES = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
         "jax_persistent_cache_min_entry_size_bytes")


def reset_compilation_cache():
    """jax decides once per process whether the cache is used: make it decide again."""
    try:
        from jax.experimental.compilation_cache import compilation_cache  # noqa: PLC0415

        compilation_cache.reset_cache()
    except (ImportError, AttributeError):
        pass


@pytest.fixture(scope="session", autouse=True)
def session_compile_cache(tmp_path_factory):
    before = {name: getattr(jax.config, name) for name in NAMES}
    reset_compilation_cache()
    for name, value in zip(NAMES, (str(tmp_path_factory.mktemp("xla_cache")), 0.0, 0),
                           strict=True):
        jax.config.update(name, value)
    yield
    for name, value in before.items():
        jax.config.update(name, value)
    reset_compilation_cache()
