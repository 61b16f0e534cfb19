"""Running input normalisation shared by the learners (DDPG and PPO).

Inputs are clipped to ±input_clip, standardised with running statistics and clipped to
±norm_clip (HER baselines' clip_obs / clip_range). `cfg` is any learner config with the fields
`normalise`, `input_clip`, `norm_clip` and `norm_eps` (DDPGConfig, PPOConfig).
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
    """Running mean and variance of a feature vector (D = feature size)."""

    mean: jax.Array  # (D,)
    var: jax.Array  # (D,) population variance
    count: jax.Array  # () samples seen; float32, so exact up to 2^24 and then ~1e-7 relative


def init_stats(size: int) -> RunningStats:
    # mean 0, var 1: before any data normalisation is the identity (up to clipping).
    return RunningStats(jnp.zeros(size), jnp.ones(size), jnp.zeros(()))


def merge_stats(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Fold samples x (N, D) into the running statistics (Chan et al.'s parallel update, which
    stays accurate in float32 where sums of squares over millions of samples would not)."""
    n = jnp.asarray(x.shape[0], jnp.float32)
    batch_mean, batch_var = x.mean(0), x.var(0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + batch_var * n + delta**2 * stats.count * n / total
    return RunningStats(mean, m2 / total, total)


def merge_weighted(stats: RunningStats, x: jax.Array, weights: jax.Array) -> RunningStats:
    """`merge_stats` of the samples x (N, D) with weight 1 where weights (N,) is 1 and left out
    where it is 0; no change when every weight is 0."""
    n = jnp.sum(weights)
    w = weights[:, None]
    batch_mean = jnp.sum(w * x, 0) / jnp.maximum(n, 1.0)
    batch_var = jnp.sum(w * (x - batch_mean) ** 2, 0) / jnp.maximum(n, 1.0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    safe_total = jnp.maximum(total, 1.0)
    mean = stats.mean + delta * n / safe_total
    m2 = stats.var * stats.count + batch_var * n + delta**2 * stats.count * n / safe_total
    merged = RunningStats(mean, m2 / safe_total, total)
    return jax.tree.map(lambda new, old: jnp.where(n > 0, new, old), merged, stats)


def fold(stats: RunningStats, x: jax.Array, input_clip: float, mask=None) -> RunningStats:
    """`merge_stats` of samples x (..., D), clipped to ±input_clip as the inputs will be; with
    a mask (...) only the samples where it is true (e.g. the states before a terminal)."""
    x = jnp.clip(x, -input_clip, input_clip).reshape(-1, x.shape[-1])
    if mask is None:
        return merge_stats(stats, x)
    return merge_weighted(stats, x, jnp.asarray(mask, jnp.float32).reshape(-1))


def normalise(cfg, stats: RunningStats, x: jax.Array) -> jax.Array:
    """x (..., D) clipped, standardised by `stats` (if cfg.normalise) and clipped again."""
    x = jnp.clip(x, -cfg.input_clip, cfg.input_clip)
    if not cfg.normalise:
        return x
    std = jnp.sqrt(jnp.maximum(stats.var, cfg.norm_eps**2))
    return jnp.clip((x - stats.mean) / std, -cfg.norm_clip, cfg.norm_clip)
