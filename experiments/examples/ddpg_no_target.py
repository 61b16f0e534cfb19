"""A user's own off-policy learner in a few lines: DDPG without target networks (the targets
follow the online networks at every step, τ = 1), the classic ablation of Lillicrap et al.

    python experiments/examples/ddpg_no_target.py --method her     # = --learner ddpg_no_target

An off-policy learner is pure functions on a state (`train.OffPolicyAgent`); this one reuses
DDPG's and changes the update. Its static config is DDPG's section (`--ddpg.*`). Any
off-policy method (rerl, her, hgg, goalgan_ddpg) then runs it, with the trainer's cadence,
n-step targets and HER relabelling.
"""

import sys

from rerl_jax import train
from rerl_jax.agents import ddpg


def update(state, batch, hp, key):
    del key
    return ddpg.update(state, batch, hp.replace(ddpg=hp.ddpg.replace(tau=1.0)))


DDPG_NO_TARGET = train.OffPolicyAgent(
    init=ddpg.init, observe=ddpg.observe, observe_goals=ddpg.observe_goals, act=ddpg.act,
    value=ddpg.value, update=update, return_bounds=ddpg.return_bounds, config="ddpg")

train.register_learner("ddpg_no_target", DDPG_NO_TARGET, overwrite=True)

if __name__ == "__main__":
    from rerl_jax import cli

    sys.exit(cli.main(["train", "--learner", "ddpg_no_target", *sys.argv[1:]]))
