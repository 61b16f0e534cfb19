"""RERL with a PPO learner (paper §1, Fig. 5(f): RERL "closely incorporated with various policy
networks such as DDPG and PPO").

The goal side is `rerl`'s, unchanged and imported: region memories, Eq. 5 selection, Eq. 9–11
goals, the §3.2 anti-goal and the §3.3 relabelling (`rerl.propose`). The learner is PPO on
unrolls of the current episode with the Eq. 2 reward under the episode's (g, ḡ); the finished
episode is inserted into its region as for `rerl` (docs/ALGORITHM.md §14).
"""

from rerl_jax.methods import rerl
from rerl_jax.methods.base import Method

RERL_PPO = Method(
    name="rerl_ppo",
    learner="ppo",
    propose=rerl.propose,
    reward=rerl.RERL_REWARD,
    reward_range=rerl.RERL.reward_range,
    uses_regions=True,
    # The memory value pull of the value network is PPOConfig.episodic_values (off by default).
    episodic=True,
    description="RERL + PPO: region memories, Eq. 5 selection, Eq. 9–11 goals, PPO on unrolls",
    configure=rerl.configure,
    config_section="rerl",
)
