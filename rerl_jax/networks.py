"""Flax (linen) networks of the learners.

Every network is conditioned on the goal g and the anti-goal ḡ by concatenation:
the policy sees (s, g, ḡ) and the critic (s, g, ḡ, a), as in HER (Andrychowicz et al., 2017)
with the anti-goal of RERL appended. Inputs are expected already normalised by the learner.

Shapes: O = observation size, G = goal size, A = action size; any leading axes broadcast.
Layers are named (`hidden_0`, ..., `out`) so that parameters can be read by name — the tests
recompute the networks with numpy matmuls from them.

PPO's heads (`GaussianPolicy`, `ValueNet`) sit on the same `MLP`.
"""

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "tanh": nn.tanh,
    "elu": nn.elu,
    "swish": nn.swish,
    "gelu": nn.gelu,
}
"""Hidden-layer activations by name (a name, not a function, so configs stay serialisable)."""


def activation_fn(name: str) -> Callable[[jax.Array], jax.Array]:
    """The activation called `name`; a one-line error naming the allowed ones otherwise."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; allowed: {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class MLP(nn.Module):
    """Dense layers with an activation between them and a linear output: (..., D) -> (..., out)."""

    hidden_sizes: Sequence[int]
    out_size: int
    activation: str = "relu"
    kernel_init: Callable | None = None  # None: flax's default (lecun normal)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation_fn(self.activation)
        init = {} if self.kernel_init is None else {"kernel_init": self.kernel_init}
        for i, size in enumerate(self.hidden_sizes):
            x = act(nn.Dense(size, name=f"hidden_{i}", **init)(x))
        return nn.Dense(self.out_size, name="out", **init)(x)


class Actor(nn.Module):
    """Deterministic policy π(s, g, ḡ): (..., O), (..., G), (..., G) -> (..., A) in [-1, 1].

    The tanh output is the action itself: environments take actions in [-1, 1].
    """

    action_size: int
    hidden_sizes: Sequence[int] = (256, 256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, goal, anti_goal], axis=-1)
        return jnp.tanh(MLP(self.hidden_sizes, self.action_size, self.activation, name="mlp")(x))


class Critic(nn.Module):
    """Action value Q(s, a | g, ḡ): (..., O), (..., G), (..., G), (..., A) -> (...)."""

    hidden_sizes: Sequence[int] = (256, 256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(
        self, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array, action: jax.Array
    ) -> jax.Array:
        x = jnp.concatenate([obs, goal, anti_goal, action], axis=-1)
        return MLP(self.hidden_sizes, 1, self.activation, name="mlp")(x)[..., 0]


class GaussianPolicy(nn.Module):
    """PPO's policy head: (..., O), (..., G), (..., G) -> (..., 2A), the parameters of brax's
    `NormalTanhDistribution` (loc and the raw scale; scale = softplus(raw) + min_std) of a
    Gaussian over the pre-tanh action u; the action is tanh(u)."""

    action_size: int
    hidden_sizes: Sequence[int] = (256, 256)
    activation: str = "swish"

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, goal, anti_goal], axis=-1)
        return MLP(self.hidden_sizes, 2 * self.action_size, self.activation, name="mlp")(x)


class ValueNet(nn.Module):
    """State value V(s | g, ḡ): (..., O), (..., G), (..., G) -> (...)."""

    hidden_sizes: Sequence[int] = (256, 256)
    activation: str = "swish"

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, goal, anti_goal], axis=-1)
        return MLP(self.hidden_sizes, 1, self.activation, name="mlp")(x)[..., 0]
