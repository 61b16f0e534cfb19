"""rerl_jax: Regioned Episodic Reinforcement Learning as one compiled JAX training loop."""

from rerl_jax import xla_flags

xla_flags.apply_defaults()  # before JAX starts a backend: see rerl_jax/xla_flags.py

__version__ = "0.1.0"
