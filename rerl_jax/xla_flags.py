"""XLA flags the trainer sets before JAX starts a backend (on `import rerl_jax`).

`--xla_gpu_experimental_enable_fusion_autotuner=false`. The fusion autotuner (on by default
in jaxlib 0.10-0.11) compiles and times a Triton version of reduction and transpose fusions
beside XLA's own. On an H100 one reduction fusion of `rerl`'s free-ant training chunk took it
7 min 23 s, and the chunk 514-526 s to compile; with the flag it compiles in 53.5 s and trains
at 665,585 env steps/s, as fast as `her` with the autotuner on (661,905). Switching off all
autotuning (`--xla_gpu_autotune_level=0`) instead compiled in 52 s but trained 40% slower
(docs/PERFORMANCE.md §8, session 22).

A flag the user already put in XLA_FLAGS wins (set it to true to get XLA's default back), and
RERL_JAX_XLA_DEFAULTS=0 sets nothing. An unknown XLA flag aborts the process, so the flag is only
set for the jaxlib versions known to have it (KNOWN_JAXLIB). Flags take effect when JAX starts
its backend: import rerl_jax before the first JAX computation.
"""

import importlib.metadata
import os

FUSION_AUTOTUNER = "--xla_gpu_experimental_enable_fusion_autotuner"
DEFAULTS = (f"{FUSION_AUTOTUNER}=false",)
KNOWN_JAXLIB = ((0, 10), (0, 11))
"""(major, minor) of the jaxlib versions whose XLA has every flag of DEFAULTS (checked: 0.10.2
on the CPU, 0.11.2 on the GPU)."""


def jaxlib_minor() -> tuple[int, int] | None:
    """(major, minor) of the installed jaxlib, without importing it; None if unreadable."""
    try:
        major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


def with_defaults(xla_flags: str, jaxlib: tuple[int, int] | None) -> str:
    """XLA_FLAGS with each flag of DEFAULTS appended unless the user set that flag already (or
    the jaxlib is not one of KNOWN_JAXLIB)."""
    if jaxlib not in KNOWN_JAXLIB:
        return xla_flags
    given = {part.split("=")[0] for part in xla_flags.split()}
    extra = [flag for flag in DEFAULTS if flag.split("=")[0] not in given]
    return " ".join([xla_flags.strip(), *extra]).strip()


def apply_defaults(environ=os.environ) -> None:
    """Put DEFAULTS into environ["XLA_FLAGS"] (see the module docstring for when it does not)."""
    if environ.get("RERL_JAX_XLA_DEFAULTS", "1") == "0":
        return
    flags = with_defaults(environ.get("XLA_FLAGS", ""), jaxlib_minor())
    if flags:
        environ["XLA_FLAGS"] = flags
