"""The compiled program of a sweep: the trainer's functions vmapped over a leading sweep axis of
runs, jitted and sharded over a 1-D device mesh (shard_map: the runs never talk), and the host
helpers that build and read that axis."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from rerl_jax.config import HParams, TrainConfig

AXIS = "sweep"  # the mesh axis name of the flattened grid × seeds axis


class SweepProgram(NamedTuple):
    """`compile_sweep`'s pieces. Arrays on the sweep axis have a leading axis of `num_slots`
    (= runs padded to a multiple of the device count) and are sharded over `mesh`."""

    trainer: Any  # train.Trainer of the allocated config
    mesh: Any  # jax.sharding.Mesh, 1-D, axis "sweep"
    num_runs: int  # P real runs
    num_slots: int  # P padded to a multiple of the devices
    init: Callable  # (keys (S, 2), hps (S,)) -> runners (S, ...)
    train_chunk: Callable  # (runners, hps) -> (runners, metrics {name: (S, I)}, proposal (S,
    #   ...)); metrics and the latest goal proposal (for goal plots) come back replicated
    evaluate: Callable  # (runners, keys (S, 2), chunk (), hps (S,)) -> EvalResult (S, ...)
    #   replicated; each run's policy acts with its own hyperparameters
    place: Callable  # host pytree with leading axis S -> global arrays sharded on it
    finite: Callable  # pytree (S, ...) -> [bool (S,)] per floating leaf (None for the others):
    #   run r's leaf holds no NaN / inf; replicated


def compile_sweep(cfg: TrainConfig, num_runs: int, *, devices=None,
                  make_train: Callable | None = None) -> SweepProgram:
    """Jitted, sharded `vmap`s of the trainer of `cfg` over a sweep axis of `num_runs`.

    devices: the mesh's devices (default every device of every process); make_train: the
    trainer factory (default `rerl_jax.train.make_train`; tests wrap its functions).
    """
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415
    from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: PLC0415

    if make_train is None:
        from rerl_jax.train import make_train  # noqa: PLC0415
    trainer = make_train(cfg)
    devices = list(jax.devices() if devices is None else devices)
    num_slots = -(-num_runs // len(devices)) * len(devices)
    mesh = Mesh(np.array(devices), (AXIS,))
    sharded = NamedSharding(mesh, PartitionSpec(AXIS))  # leading axis split over devices
    replicated = NamedSharding(mesh, PartitionSpec())
    run = PartitionSpec(AXIS)  # shard_map spec of a pytree with the sweep axis first

    def train_chunk(runners, hps):
        runners, metrics = jax.vmap(trainer.train_chunk_fn)(runners, hps)
        return runners, metrics, getattr(runners, "proposal", {})

    def evaluate(runners, keys, chunk, hps):
        keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, chunk)
        return jax.vmap(trainer.evaluate_fn)(runners, keys, hps)

    def local(fn, in_specs):
        """`fn` on each device's own slice of the sweep axis (shard_map): the runs never talk,
        so no collective enters the program. Left to GSPMD, the vmapped while loops (goal
        kernel, MJX solver) would all-reduce their predicates every trip and top_k would
        all-gather its operand (seen in the compiled HLO)."""
        if not hasattr(jax, "shard_map"):  # older jax: GSPMD propagation from the shardings
            return fn
        # No replication checking: the program has no collectives to check, and the check
        # rejects lax.conds (MJX) whose branches differ only in what varies over devices.
        check = "check_vma" if "check_vma" in inspect.signature(jax.shard_map).parameters else (
            "check_rep")
        return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=PartitionSpec(AXIS),
                             **{check: False})

    def place(tree):
        """Host arrays (leading axis S) -> global arrays; each process fills its own shards."""
        def one(x):
            x = np.asarray(x)
            spec = sharded if x.ndim else replicated
            return jax.make_array_from_callback(x.shape, spec, lambda index: x[index])
        return jax.tree.map(one, tree)

    def finite(tree):
        return [None if x is None else jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
                for x in jax.tree.leaves(_floats(tree), is_leaf=lambda x: x is None)]

    return SweepProgram(
        trainer=trainer, mesh=mesh, num_runs=num_runs, num_slots=num_slots,
        init=jax.jit(local(jax.vmap(trainer.init_fn), (run, run)), out_shardings=sharded),
        # Runner states stay sharded; the per-iteration metrics are gathered (a few floats a run).
        train_chunk=jax.jit(local(train_chunk, (run, run)),
                            out_shardings=(sharded, replicated, replicated), donate_argnums=0),
        evaluate=jax.jit(local(evaluate, (run, run, PartitionSpec(), run)),
                         out_shardings=replicated),
        place=place,
        finite=jax.jit(finite, out_shardings=replicated),
    )


def _floats(tree):
    """The tree with its non-floating leaves (counters, keys) replaced by None."""
    import jax  # noqa: PLC0415
    import jax.numpy as jnp  # noqa: PLC0415

    return jax.tree.map(lambda x: x if jnp.issubdtype(x.dtype, jnp.inexact) else None, tree)


def local_runs(tree, num_runs: int) -> list[int]:
    """The real runs (< num_runs) whose slice of the sweep axis lives on this process."""
    import jax  # noqa: PLC0415

    leaf = jax.tree.leaves(tree)[0]
    out = set()
    for shard in leaf.addressable_shards:
        start, stop, _ = (shard.index[0] if shard.index else slice(None)).indices(leaf.shape[0])
        out.update(range(start, min(stop, num_runs)))
    return sorted(out)


def run_slice(tree, r: int):
    """Run r's slice of a sweep-axis pytree as host numpy arrays, read from this process's own
    shard of each leaf (only run r's rows are copied; no gather of the whole state)."""
    import jax  # noqa: PLC0415

    def one(x):
        for shard in x.addressable_shards:
            start, stop, _ = (shard.index[0] if shard.index else slice(None)).indices(x.shape[0])
            if start <= r < stop:
                return np.asarray(jax.device_get(shard.data[r - start]))
        raise ValueError(f"run {r}'s slice is not on this process")
    return jax.tree.map(one, tree)


def stack_runs(hps: Sequence[HParams], seeds: Sequence[int], num_slots: int):
    """Host arrays for the sweep axis: (init keys (S, 2), eval keys (S, 2), hps (S,)).

    Run r has the keys `rerl-jax train --seed seeds[r]` uses: PRNGKey(seed) split into an init
    and an eval key (the eval key of chunk c is fold_in(eval key, c)). Slots past the runs
    repeat the last run (padding; their outputs are dropped).
    """
    import jax  # noqa: PLC0415

    order = list(range(len(hps))) + [len(hps) - 1] * (num_slots - len(hps))
    keys = np.stack([np.asarray(jax.random.split(jax.random.PRNGKey(seeds[r]))) for r in order])
    # float32 / int32, as jit traces the Python scalars of a single run's HParams.
    stack = lambda *xs: np.stack([np.asarray(x, jax.dtypes.canonicalize_dtype(  # noqa: E731
        np.asarray(x).dtype)) for x in xs])
    hp = jax.tree.map(stack, *[hps[r] for r in order])
    return keys[:, 0], keys[:, 1], hp
