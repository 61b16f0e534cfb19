"""rerl_jax/xla_flags.py: the XLA flags set on import (the H100's slow rerl compile)."""

import os
import subprocess
import sys

from rerl_jax import xla_flags

FLAG = "--xla_gpu_experimental_enable_fusion_autotuner"


def test_defaults_appended_and_others_kept():
    assert xla_flags.with_defaults("", (0, 10)) == f"{FLAG}=false"
    kept = xla_flags.with_defaults(" --xla_force_host_platform_device_count=2 ", (0, 11))
    assert kept == f"--xla_force_host_platform_device_count=2 {FLAG}=false"


def test_the_users_value_wins():
    for given in (f"{FLAG}=true", FLAG, f"--xla_dump_to=/tmp/d {FLAG}=true"):
        assert xla_flags.with_defaults(given, (0, 11)) == given


def test_unknown_jaxlib_gets_nothing():
    # XLA aborts on a flag it does not know: a jaxlib outside KNOWN_JAXLIB is left alone.
    for version in ((0, 12), (1, 0), None):
        assert xla_flags.with_defaults("--xla_dump_to=/tmp/d", version) == "--xla_dump_to=/tmp/d"


def test_opt_out_sets_nothing():
    environ = {"RERL_JAX_XLA_DEFAULTS": "0"}
    xla_flags.apply_defaults(environ)
    assert "XLA_FLAGS" not in environ
    environ = {"XLA_FLAGS": "--xla_dump_to=/tmp/d"}
    xla_flags.apply_defaults(environ)
    assert environ["XLA_FLAGS"].split()[0] == "--xla_dump_to=/tmp/d"


def test_installed_jaxlib_accepts_the_flags():
    """A fresh process that imports rerl_jax and then runs JAX: XLA parses the flags when its
    backend starts and aborts on an unknown one, so this fails if KNOWN_JAXLIB is wrong about
    the installed jaxlib."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS",
                                                             "RERL_JAX_XLA_DEFAULTS")}
    code = ("import os, rerl_jax, jax; print(os.environ['XLA_FLAGS']); "
            "print(float(jax.numpy.ones(3).sum()))")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-500:]
    assert done.stdout.split() == [f"{FLAG}=false", "3.0"]
