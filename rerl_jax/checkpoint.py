"""Orbax checkpoints of the whole runner state, plus the host loop's counters.

`RUN_DIR/checkpoints/<chunk>/` holds two items: `state`, the RunnerState as an arbitrary
pytree (whatever the method's learner, memory and goal states are), and `host`, a small JSON
of the host loop's counters (chunk, env steps, wall-clock so far). Restoring needs a template
of the same structure: `trainer.init(...)` of the run's config builds it.

Saves are synchronous and atomic (orbax writes into a temporary directory and renames it when
complete), so `kill -9` at any moment leaves only whole checkpoints behind. The last
`keep` checkpoints are kept. Zero-size arrays (e.g. an MJX state's empty actuator activations,
in the envs a staggered run carries) are not written; the template gives them back.
"""

from __future__ import annotations

import gc
import itertools
import logging
import sys
import threading
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from rerl_jax.config import ConfigError

# orbax logs every save at INFO through absl; a run's output is the progress bar.
logging.getLogger("absl").setLevel(logging.WARNING)


class Checkpointer:
    """Save / restore (runner state, host counters) at integer steps (= chunks done)."""

    def __init__(self, directory, *, keep: int = 3, read_only: bool = False):
        import orbax.checkpoint as ocp  # noqa: PLC0415  (slow import: only where needed)

        self._ocp = ocp
        self.directory = Path(directory).absolute()
        if read_only and not self.directory.is_dir():
            raise ConfigError(f"no checkpoints in {self.directory.parent} (missing "
                              f"{self.directory.name}/)")
        # Readers open it without read_only (which only makes orbax log warnings) and never
        # save, so nothing is deleted or created.
        options = ocp.CheckpointManagerOptions(
            max_to_keep=None if read_only else keep, create=not read_only,
            enable_async_checkpointing=False)
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, None if there is none."""
        self._manager.reload()
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        self._manager.reload()
        return list(self._manager.all_steps())

    def save(self, step: int, state, host: dict) -> None:
        """Write checkpoint `step` (overwrites nothing: an existing step is replaced only
        after the new one is complete)."""
        ocp = self._ocp
        if step in self.all_steps():
            self._manager.delete(step)  # a resumed run re-reaching a step it had saved
        self._manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_without_empty(state)), host=ocp.args.JsonSave(host)))
        self._manager.wait_until_finished()

    def restore(self, template, step: int | None = None):
        """(state, host) of checkpoint `step` (default: the latest), shaped like `template`.

        A missing or unreadable checkpoint, or one whose structure differs from the template
        (another config or code version), is a ConfigError. A checkpoint of an older version
        that lacks only leaves added since (`ADDED_LEAVES`) loads, with them filled in.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise ConfigError(f"no complete checkpoint in {self.directory}")
        # Abstract arrays placed on the default device: works for a concrete template and for
        # one from jax.eval_shape(trainer.init_fn, ...), which costs no compute.
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        abstract = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=device), template)
        # Before the restore: a failing one's late errors can be printed while it unwinds.
        _ignore_late_event_loop_errors()
        try:
            restored = self._read(step, abstract)
            state = restored["state"]
        except Exception as err:  # noqa: BLE001  (orbax raises many kinds; all mean "unusable")
            gc.collect()  # collect the failed futures now, while the filters are in place
            restored = self._read_older(step, abstract)
            if restored is None:
                reason = " ".join(str(err).split())[:200] or type(err).__name__
                raise ConfigError(f"checkpoint {self.directory / str(step)} is unreadable or "
                                  f"does not match this run's config ({reason})") from None
            state = restored["state"]
        state, host = _with_empty(state, template), restored["host"]
        _check_same_shapes(template, state, self.directory / str(step))
        return state, dict(host)

    def _read(self, step: int, abstract):
        ocp = self._ocp
        return self._manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(_without_empty(abstract)),
            host=ocp.args.JsonRestore()))

    def _read_older(self, step: int, abstract):
        """A checkpoint written before the leaves of `ADDED_LEAVES` existed: read without them,
        then filled in with what such a run had. None if that does not match either."""
        template = flax.serialization.to_state_dict(abstract)
        present = [path for path in ADDED_LEAVES if _pop(template, path, dry_run=True)]
        # A checkpoint may lack any of them (one written between two additions lacks only
        # the later): the subsets are tried smallest first, 2^len(ADDED_LEAVES) reads at most.
        for size in range(1, len(present) + 1):
            for missing in itertools.combinations(present, size):
                legacy = flax.serialization.to_state_dict(abstract)
                for path in missing:
                    _pop(legacy, path)
                try:
                    restored = self._read(step, legacy)
                except Exception:  # noqa: BLE001  (as in `restore`)
                    gc.collect()
                    continue
                state = restored["state"]
                for path in missing:
                    _put(state, path, ADDED_LEAVES[path](_pop(template, path, dry_run=True)))
                return {"state": flax.serialization.from_state_dict(abstract, state),
                        "host": restored["host"]}
        return None

    def close(self) -> None:
        self._manager.close()


# Leaves the runner state gained after run directories were written, each with the value that
# an older run had without it (so that those run directories still load for eval, play and
# --resume): path in the state dict -> fill(the template's ShapeDtypeStruct).
ADDED_LEAVES = {
    # Session 24, off-policy restarts (`RegionMemory.restarted`): no run before had one.
    ("memory", "restarted"): lambda leaf: jnp.zeros(leaf.shape, leaf.dtype),
    # Session 38, PPO's adaptive learning rate (`PPOState.lr_scale`): 1 is the fixed rate.
    ("learner", "lr_scale"): lambda leaf: jnp.ones(leaf.shape, leaf.dtype),
}


def _pop(tree: dict, path: tuple, dry_run: bool = False):
    """Remove and return tree[path[0]][path[1]]... (None if absent); dry_run leaves it."""
    *parents, last = path
    for key in parents:
        if not isinstance(tree, dict) or key not in tree:
            return None
        tree = tree[key]
    if not isinstance(tree, dict) or last not in tree:
        return None
    return tree[last] if dry_run else tree.pop(last)


def _put(tree: dict, path: tuple, value) -> None:
    *parents, last = path
    for key in parents:
        tree = tree[key]
    tree[last] = value


# asyncio's log records about futures and tasks a failed restore abandoned.
_ABANDONED_ASYNCIO_RECORDS = ("Future exception was never retrieved",
                              "Task exception was never retrieved",
                              "Task was destroyed but it is pending")


def _ignore_late_event_loop_errors() -> None:
    """Drop the late noise of orbax's abandoned reads after a failed restore.

    When one item of a restore fails, orbax's event loop closes while tensorstore reads of
    the other arrays are still in flight. As each finishes, its callback tries to wake the
    closed loop and raises `RuntimeError: Event loop is closed` in a tensorstore thread
    (reported through sys.unraisablehook, or printed through sys.excepthook /
    threading.excepthook depending on the thread), and the failed futures are later
    garbage-collected with asyncio's log records of _ABANDONED_ASYNCIO_RECORDS. Printed, they
    bury the one-line error under tracebacks; formatted in a background thread while the main
    thread parses source (tyro reads docstrings), they can trip CPython 3.11's non-thread-safe
    AST recursion counter (a SystemError). This drops exactly that error (on all three hooks)
    and those records, unformatted, and hands everything else on. Installed once per process,
    before any restore (the first reads can fail while the restore is still unwinding).
    """
    if getattr(sys.unraisablehook, "_drops_closed_loop", False):
        return

    def closed_loop(error) -> bool:
        return isinstance(error, RuntimeError) and str(error) == "Event loop is closed"

    previous_unraisable, previous_except = sys.unraisablehook, sys.excepthook
    previous_thread = threading.excepthook

    def unraisable_hook(unraisable):
        if not closed_loop(unraisable.exc_value):
            previous_unraisable(unraisable)

    def except_hook(kind, error, traceback):
        if not closed_loop(error):
            previous_except(kind, error, traceback)

    def thread_hook(args):
        if not closed_loop(args.exc_value):
            previous_thread(args)

    unraisable_hook._drops_closed_loop = True
    sys.unraisablehook, sys.excepthook = unraisable_hook, except_hook
    threading.excepthook = thread_hook
    # The record's first line names the future's class: "_GatheringFuture exception was
    # never retrieved" as well as "Future exception ...".
    logging.getLogger("asyncio").addFilter(lambda record: not any(
        text in str(record.msg).partition("\n")[0] for text in _ABANDONED_ASYNCIO_RECORDS))


def _is_empty(x) -> bool:
    return x is not None and 0 in np.shape(x)


def _without_empty(tree):
    """`tree` with its zero-size arrays replaced by None (orbax cannot write them)."""
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _with_empty(restored, template):
    """The inverse of `_without_empty`: zero-size arrays shaped as in `template` put back."""
    leaves, treedef = jax.tree.flatten(template)
    kept = iter(jax.tree.leaves(restored))
    return treedef.unflatten([jnp.zeros(np.shape(x), x.dtype) if _is_empty(x) else next(kept)
                              for x in leaves])


def _check_same_shapes(template, state, where) -> None:
    want = jax.tree.map(lambda x: (np.shape(x), np.dtype(x.dtype)), template)
    got = jax.tree.map(lambda x: (np.shape(x), np.dtype(x.dtype)), state)
    if jax.tree.structure(template) != jax.tree.structure(state) or want != got:
        raise ConfigError(f"checkpoint {where} does not match this run's config (array shapes "
                          "differ)")


@jax.jit
def _finite_flags(tree):
    return [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]


def first_nonfinite(tree, prefix: str = "") -> str | None:
    """Path (e.g. "learner.critic_params['params']['Dense_0']['kernel']") of the first
    floating-point leaf holding a NaN or inf, None when every leaf is finite."""
    floats = jax.tree.map(lambda x: x if jnp.issubdtype(x.dtype, jnp.inexact) else None, tree)
    flags = jax.device_get(_finite_flags(floats))
    if all(flags):
        return None
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(floats)[0]]
    for path, ok in zip(paths, flags, strict=True):
        if not ok:
            return prefix + path.lstrip(".")
    return prefix
