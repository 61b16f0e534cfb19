"""Test session setup: one persistent XLA compilation cache for the whole session.

Most tests build a trainer with `make_train`, whose jitted functions are fresh closures, so jax's
in-memory cache never hits across tests; many of them compile the same programs (the tiny
configs recur across modules). The persistent cache, keyed by the compiled program itself,
compiles each distinct program once per session. It lives in a temporary directory and starts
empty, so a test sees what it would see alone, only sooner.
"""

import os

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


def shared_cache_dir(tmp_path_factory):
    """The session's cache folder, one for all pytest-xdist workers: each worker's basetemp is
    `<session basetemp>/popen-gwN`, so their parent is the session's own folder. A program one
    worker compiled is then read by the other instead of compiled again. jax writes an entry
    whole at its first compile; a reader that meets a half-written one warns and compiles
    (jax's `_cache_read`), so sharing can cost a compile but never a wrong program."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER") and base.name.startswith("popen-"):
        base = base.parent
    folder = base / "xla_cache_shared"
    folder.mkdir(exist_ok=True)
    return folder


@pytest.fixture(scope="session", autouse=True)
def session_compile_cache(tmp_path_factory):
    before = {name: getattr(jax.config, name) for name in NAMES}
    reset_compilation_cache()
    for name, value in zip(NAMES, (str(shared_cache_dir(tmp_path_factory)), 0.0, 0),
                           strict=True):
        jax.config.update(name, value)
    yield
    for name, value in before.items():
        jax.config.update(name, value)
    reset_compilation_cache()
