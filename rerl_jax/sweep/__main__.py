"""`python -m rerl_jax.sweep ...`."""

import sys

from rerl_jax.sweep.command import main

sys.exit(main())
