"""Learning speed (issue 12): eval success vs wall-clock on one device, variant against variant.

Each variant is a config (the env's defaults of experiments/configs/<env>.json, --method, then
the variant's overrides) trained as one vmapped sweep of --seeds seeds (rerl_jax.sweep's
compiled program) for --minutes of wall-clock, the variants one after the other, each alone on
the device. All seeds are evaluated together about every --eval-every-s seconds (after the first
chunk that ends past it). Measured per variant:

  compile s          building the trainer, init, and the ahead-of-time compile of the chunk and
                     the evaluation; done before the clock starts, so it is not on the curves
  wall-clock axis    time since training started: chunks + evaluations (a user waits for
                     both; the evaluations' share is printed), from an eval at t = 0;
                     seconds in the JSON and CSV, minutes on the plot
  t→0.5, t→0.8       the first eval whose success, mean over the seeds, is ≥ the level
  success@10/30 min  the last eval at or before that time, mean ± std over the seeds ("beyond
                     budget" when the variant stopped earlier)
  last 2 min         each seed's mean success over the evals of the run's last 2 minutes,
                     then mean ± std over the seeds (and how many evals): a seed's level, where
                     one eval is a draw from it (session 35: a seed of PPO on the free ant
                     moved between 0.05 and 0.85 from one eval to the next)
  env steps/s        every seed's env steps over the time spent in chunks (evaluations left out)

A run longer than one device call (at most 600 s, compile included): --state DIR saves each
variant's learner state, curve and clock in DIR when it ends, and a later invocation with the
same flags and --state DIR goes on from there, --minutes then the total (e.g. --minutes 6.5,
then --minutes 10 on the still-warm machine); the compile of the second call is left out too,
and the JSON's "resumed" says where each call took over.

Training runs until the budget is spent, past the config's total_env_steps if need be (its
schedules, e.g. rerl's temperature, then stay at their end; the log says when). Out folder:
learning_speed.json (versions, device, configs, curves, summaries; rewritten after every eval,
so a run cut short keeps what it measured; each curve point's `train` holds the training metrics
of the chunk before it, means over seeds and iterations, and the eval line prints those named by
--print-metrics), curves.csv (one row per eval and seed: success,
the mean final distance ‖φ(s_T) − g*‖, the share of eval episodes ended by a terminal, the
share of saturated action entries, |a| ≥ 0.95, over their live steps, and where the falls lie:
the share that fell before reaching g*, that fell after it, the mean fall time k/T and distance
to g* at a fall before it, `rerl_jax.evaluate.fall_stats`, empty where nothing fell),
success_vs_wallclock.png (mean ± std over seeds, a line per variant; beside it the same curves
against env steps). Each eval in the JSON also holds every seed's success and fall share per
eval goal, and at the end of a variant one line (`failure_map`) says where its last 2 minutes'
evals fail: by the direction and distance of g* from the origin, and whether the failures
recur on the same goals (a gait that cannot go some way) or scatter as independent draws would
(a gait that falls at random).

On the GPU (after the command prefix of docs/PERFORMANCE.md; one device is used even where
there are more):

    python3 experiments/bench/learning_speed.py --env free_ant --method her --minutes 5 \
        --variants ref --variant-json 'gamma99={"hp": {"gamma": 0.99}}'

A variant is a JSON object of TrainConfig fields merged by `config_from_dict` (nested sections
such as {"hp": {...}, "ddpg": {...}}, "method", "iterations_per_chunk" — keep a chunk to a few
seconds so the evaluations land near their cadence). Built-in ones are in VARIANTS; more come
from --variant-json NAME=JSON (repeatable; --variants may name them to set the order, the
others run after the named ones). Processes that share one GPU start training together with
--barrier DIR --barrier-size N (gpu_learning.sh does this; see wait_for_peers). Bad input: one
line on stderr, exit code 2.
"""

import argparse
import csv
import dataclasses
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [ROOT]

# Named variants: overrides on top of the env's defaults and --method. One line each.
# The ant envs as they were before issue 12 (no health check, reset noise on every qpos entry).
_OLD_ANT = {"env_kwargs": ["terminate_when_unhealthy=0", "reset_noise_on=all"]}
# TD3 with the update cadence of issue 12: gradient steps every 10 env steps per env, 3-step
# targets, γ 0.99 (T = 500), no uniform random actions (they flip the ant), a light action L2.
_TD3 = {"learner": "td3", "update_period": 10, "n_step": 3, "batch_size": 4096,
        "hp": {"gamma": 0.99, "ddpg": {"random_action_prob": 0.0, "action_l2": 0.1}}}
# RERL's readings of issue 13 that cost no compute (all but V per candidate state).
_CHEAP13 = {"after_goal": "target", "anti_goal": "start", "reward": "shifted"}
VARIANTS: dict[str, dict] = {
    "ref": {},  # the env's defaults exactly as committed
    "ref_old_ant": _OLD_ANT,  # the committed config on the ant envs as they were (issue 12)
    "td3_s4": {**_TD3, "updates_per_env_step": 0.001},  # ≈ 4 samples per env step
    # TD3 (twin critics, target smoothing, actor delay 2, goal stats over trained goals) with
    # every other setting as committed: the learner alone changed (td3_s4 also changed γ,
    # action L2, ε, n-step and the cadence, and saturated its actions).
    "td3": {"learner": "td3"},
    "td3_s16": {**_TD3, "batch_size": 8192, "updates_per_env_step": 0.002},  # ≈ 16
    "ddpg_s4": {**_TD3, "learner": "ddpg", "updates_per_env_step": 0.001},
    # ≈ 20 samples per env step at minibatch 1024, updates every 50 steps (session 20, CPU):
    # the committed DDPG, and TD3 as above.
    "ddpg_r20": {"update_period": 50, "updates_per_env_step": 0.02},
    "td3_r20": {**_TD3, "batch_size": 1024, "updates_per_env_step": 0.02},
    "ddpg_r20_p1": {"update_period": 50, "updates_per_env_step": 0.02, "terminal_penalty": 1.0},
    "td3_s4_p1": {**_TD3, "updates_per_env_step": 0.001, "terminal_penalty": 1.0},
    "td3_s4_rel": {**_TD3, "updates_per_env_step": 0.001, "td3": {"relative_goals": True}},
    "td3_point": {**_TD3, "updates_per_env_step": 0.00125,  # ≈ 5 samples per env step
                  "hp": {"gamma": 0.98}},
    # The point envs' committed minibatch and update ratio (256, 0.02: ≈ 5 samples per env step
    # in 16× more gradient steps than td3_point), with the cadence; TD3 + 3-step, or DDPG.
    "td3_point_b256": {**_TD3, "batch_size": 256, "updates_per_env_step": 0.02,
                       "hp": {"gamma": 0.98}},
    "ddpg_point_p10": {"update_period": 10},
    # RERL's readings (issue 13), one switch at a time against "ref", then all of them.
    "after_target": {"rerl": {"after_goal": "target"}},
    "anti_start": {"rerl": {"anti_goal": "start"}},
    "v_state": {"rerl": {"candidate_value": "state"}},
    "beta_inf": {"hp": {"rerl": {"beta": float("inf")}}},
    "shifted": {"rerl": {"reward": "shifted"}},
    "score_target": {"rerl": {"region_score": "target_distance"}},
    "cap2048": {"region_capacity": 2048},  # no episode dropped at B = 1024 (point_maze C = 400)
    # Staggered proposal groups (issue 13, docs/ALGORITHM.md §9a): S× the proposals at one B.
    "groups4": {"proposal_groups": 4},
    "groups8": {"proposal_groups": 8},
    "groups8_cap2048": {"proposal_groups": 8, "region_capacity": 2048},
    "all13": {"rerl": {**_CHEAP13, "candidate_value": "state"},
              "hp": {"rerl": {"beta": float("inf")}}, "region_capacity": 2048},
    # The same without V per candidate state (6× slower on the CPU: the critic on N·C·T states
    # per proposal) and at the config's C: the readings that cost nothing.
    "all13_vtraj": {"rerl": _CHEAP13, "hp": {"rerl": {"beta": float("inf")}}},
    # A share of the envs on their own task g* (hp.rerl.target_share): Eq. 11's Euclidean goals
    # park the top corridor's targets at the pocket's wall (docs/RESULTS.md, session 10).
    # point_maze's committed config has 0.5, so "ref" there is share50 and "paper" the paper's 0.
    "paper": {"hp": {"rerl": {"target_share": 0.0}}},
    "share25": {"hp": {"rerl": {"target_share": 0.25}}},
    "share50": {"hp": {"rerl": {"target_share": 0.5}}},
    "share50_vtraj": {"rerl": _CHEAP13,
                      "hp": {"rerl": {"beta": float("inf"), "target_share": 0.5}}},
    # Eq. 11's distance to g* along the maze (rerl.goal_distance = geodesic, the env's wall
    # map): alone at the paper's share 0, and on top of point_maze's committed share 0.5.
    "geodesic": {"rerl": {"goal_distance": "geodesic"}, "hp": {"rerl": {"target_share": 0.0}}},
    "geodesic_share50": {"rerl": {"goal_distance": "geodesic"},
                         "hp": {"rerl": {"target_share": 0.5}}},
    "hgg_geodesic": {"hgg": {"goal_distance": "geodesic"}},  # G-HGG's distance, for --method hgg
    # γ = 1 − 1/T (HER baselines' rule; point_maze T = 200, its config's γ since session 12):
    # at 0.98 a goal 107 steps away (the top corridor's end at full speed) is valued −44
    # against −50 for never. gamma098 is point_maze's config before session 12.
    "gamma995": {"hp": {"gamma": 0.995}},
    "gamma098": {"hp": {"gamma": 0.98}},
    # The ants' γ is 0.98 (T = 500): a fall (V_fail = −50) costs about as much as failing
    # upright 150 steps from g (−47.6); at 0.99 the two are −100 and −77.9.
    "gamma099": {"hp": {"gamma": 0.99}},
    # ant_maze under `dense` (session 41, shaping_optimum.py): at γ 0.98 and the trained ant's
    # 0.12 m a step, standing at the wall below a far-arm goal earns more than the walk round
    # for 30 of the 112 eval goals (the ant's own failures), at 0.99 for 12, at 0.995 for 1;
    # Eq. 2 with ḡ = φ(s_0) for 12, 3 and 0. reward_geodesic: `dense` (the ants' PPO reward,
    # named so that the variant means the same on any env) with −d along the corridors (uses
    # the map, a diagnostic): none at any γ.
    "eq2_gamma995": {"rerl": {"reward": "eq2"}, "hp": {"gamma": 0.995}},
    "reward_geodesic": {"rerl": {"reward": "dense", "reward_distance": "geodesic"}},
    # Samples replayed per env step (point_maze commits UTD 0.02 x minibatch 256 = 5.1; HER
    # baselines replay about 100). batch1024: 4x the samples at the same gradient steps (on a
    # GPU nearly free); utd004: 2x the gradient steps at the committed minibatch.
    "batch1024": {"batch_size": 1024},
    "utd004": {"updates_per_env_step": 0.04},
    # n-step TD targets (TrainConfig.n_step; off-policy, biased by the exploring policy's noise):
    # point_maze's top corridor is ≥ 107 steps from the start, and a 1-step target moves value
    # one step back per target-network lag.
    # nstep1: 1-step targets, point_maze's default before session 16 made its off-policy one 5;
    # pre_s16: rerl's whole point_maze config before session 16 (1-step, Eq. 2's reward);
    # eq2: Eq. 2's reward (the paper's) at today's 5 steps, where point_maze now has HER's.
    # pre_s18: rerl's point_maze config before session 18 (5 steps, stay at g); her's is nstep5.
    "nstep1": {"n_step": 1},
    "pre_s16": {"n_step": 1, "rerl": {"reward": "eq2", "after_goal": "stay"}},
    # Every one-switch reading of issue 13's ablation (session 28) set back at once: the
    # paper's literal RERL beside the committed point_maze config.
    "literal": {"n_step": 1, "rerl": {"reward": "eq2", "after_goal": "stay"},
                "hp": {"gamma": 0.98, "episodic_weight": 0.1, "rerl": {"target_share": 0.0}}},
    "pre_s18": {"n_step": 5, "rerl": {"after_goal": "stay"}},
    # eq2 is also the ants' rerl_ppo config before session 36 (now `dense`, the `ref` there).
    "eq2": {"rerl": {"reward": "eq2"}},
    "stay": {"rerl": {"after_goal": "stay"}},  # Algorithm 2 as written: g kept once reached
    # dense: the paper's §2 reward before Eq. 2 (1 on success, else −‖φ(s) − g‖; no anti-goal,
    # no clamp): does the shaping without Eq. 2's min(0, ·) keep Eq. 2's early lead and lose its
    # cap (session 16: 0.882)?
    "dense": {"rerl": {"reward": "dense"}},
    "nstep3": {"n_step": 3},
    "nstep5": {"n_step": 5},
    "nstep10": {"n_step": 10},
    # rerl's episodic term off under 5-step targets: does the n-step return make it redundant?
    "nstep5_lam0": {"n_step": 5, "hp": {"episodic_weight": 0.0}},
    # RERL's goals under HER's sparse reward (rerl.reward = sparse): the curriculum against HER
    # with the reward held equal; at point_maze's committed share 0.5, and at the paper's 0.
    "sparse": {"rerl": {"reward": "sparse"}},
    "sparse_paper": {"rerl": {"reward": "sparse"}, "hp": {"rerl": {"target_share": 0.0}}},
    # Every env on its own task (g*, ḡ = φ(s_0)) under Eq. 2: RERL's memories and reward
    # without its generated goals, the cell that tells the goals' share of rerl's lead.
    # free_ant's PPO learners run it as their ref since session 31 (`paper` is their old 0).
    "share100": {"hp": {"rerl": {"target_share": 1.0}}},
    # Why rerl under the sparse reward trails her (session 14): minibatches from the whole
    # N·C buffer (replay_regions = stored) instead of the regions used this iteration (one region
    # of C = 400 takes most envs late); one region of N·C trajectories; no episodic term.
    "stored": {"replay_regions": "stored"},
    "sparse_stored": {"rerl": {"reward": "sparse"}, "replay_regions": "stored"},
    "sparse_n1": {"rerl": {"reward": "sparse"}, "num_regions": 1, "region_capacity": 2000},
    "sparse_lam0": {"rerl": {"reward": "sparse"}, "hp": {"episodic_weight": 0.0}},
    # The episodic term's weight λ (hp.episodic_weight; HParams' default 0.1) under Eq. 2: off,
    # and a tenth. Under the sparse reward λ = 0 (sparse_lam0) doubled rerl's area (session 14).
    "lam0": {"hp": {"episodic_weight": 0.0}},
    # point_maze's committed λ is 0.01 since session 14; lam01 is its config before.
    "lam01": {"hp": {"episodic_weight": 0.1}},
    "lam001": {"hp": {"episodic_weight": 0.01}},
    # Every env on g* under the sparse reward: rerl's memories, episodic term and ḡ input
    # against her with nothing else changed; then also one buffer and no episodic term, which
    # leaves only the ḡ input (φ(s_0) here, 0 in her) between the two.
    "sparse_share100": {"rerl": {"reward": "sparse"}, "hp": {"rerl": {"target_share": 1.0}}},
    "sparse_share100_n1_lam0": {"rerl": {"reward": "sparse"}, "num_regions": 1,
                                "region_capacity": 2000,
                                "hp": {"episodic_weight": 0.0, "rerl": {"target_share": 1.0}}},
    # PPO on the ant (issue 14) at brax's tuned ant recipe where our loop allows it: 4096 envs,
    # unroll 5, 32 minibatches, 4 epochs, lr 3e-4, entropy 1e-2, γ 0.97, no global clip. brax
    # collects 16 unrolls per env per update (80 steps); 80 does not divide T = 500, so 20
    # (an update every 100 steps). Reward scaling stays 1: our shaped rewards are already
    # −10 to −20 per step, brax's ant ≈ +1 (scaled by 10 to the same size).
    # V_fail at the fall (TrainConfig.terminal_value before session 19): under Eq. 2 a flip
    # keeps the progress made, and a rerl ant learned to flip (docs/ALGORITHM.md §8a).
    "terminal_state": {"terminal_value": "state"},
    # A fall costs p = 1 more per remaining step than the floor (session 20): under HER's
    # sparse reward it is then worse than failing upright, as brax's healthy reward makes it.
    "penalty1": {"terminal_penalty": 1.0},
    # point_maze's committed recipe (γ = 1 − 1/T, 10-step targets, λ 0.01, half the envs on
    # their own task, HER's reward, g* once g is reached) on another env, e.g. the ants
    # (session 22); pm_her is its part that her reads.
    "pm": {"hp": {"gamma": 0.995, "episodic_weight": 0.01, "rerl": {"target_share": 0.5}},
           "n_step": 10, "rerl": {"reward": "sparse", "after_goal": "target"}},
    "pm_her": {"hp": {"gamma": 0.995}, "n_step": 10},
    # Fewer uniform random actions (HER's ε = 0.3 is the default): around a zero actor they end
    # 91% of free_ant's episodes by a flip, 38% of env steps live; 0.1: 63% / 64%; 0: 9% / 97%
    # (experiments/bench/ant_exploration.py, session 22).
    "rand0": {"hp": {"ddpg": {"random_action_prob": 0.0}}},
    "rand01": {"hp": {"ddpg": {"random_action_prob": 0.1}}},
    # Off-policy restarts (restart_on_terminal, session 24): a fallen ant goes on from its
    # episode's start and every life is replayed, where the committed rule masks the steps
    # after the first fall (72% of free_ant's env steps under her's ε = 0.3, CPU, session 22).
    "restart": {"restart_on_terminal": True},
    "restart_rand0": {"restart_on_terminal": True, "hp": {"ddpg": {"random_action_prob": 0.0}}},
    # free_ant's off-policy config before session 29, which made restarts its default (her
    # 0.443 against 0.237 and rerl 0.530 against 0.163 after 7 min on a shared H200): the
    # episode ends at the first fall. The reference for the committed config on free_ant.
    "pre_s29": {"restart_on_terminal": False},
    # Restarts (as committed on free_ant) with a small fall penalty: p = 1 froze session 29's
    # her (0.037, flipped 0.2, final distance ≈ the start's), p = 0.1 is a tenth of it.
    "restart_penalty01": {"restart_on_terminal": True, "terminal_penalty": 0.1},
    # The off-policy goal normaliser's statistics (DDPGConfig.goal_stats_from, session 33):
    # ant_maze's config takes them from the trained goals (desired and relabelled, as HER
    # baselines' sampler does) since session 33; gstats_achieved is its rule before (82% of
    # its eval goals clipped at ±5σ after 0.5 M CPU env steps, experiments/bench/
    # goal_clipping.py), gstats_trained the same switch for the free ant.
    "gstats_achieved": {"ddpg": {"goal_stats_from": "achieved"}},
    "gstats_trained": {"ddpg": {"goal_stats_from": "trained"}},
    # The same for the PPO learners (PPOConfig.goal_stats_from; ant_maze's since session 33).
    "ppo_gstats_achieved": {"ppo": {"goal_stats_from": "achieved"}},
    "ppo_gstats_trained": {"ppo": {"goal_stats_from": "trained"}},
    "restart_rand01": {"restart_on_terminal": True, "hp": {"ddpg": {"random_action_prob": 0.1}}},
    # rerl_ppo's policy on g alone (ḡ zeroed, the value network still sees it), as goalgan's
    # and sr's are: with share100 the two cells that part goalgan's lead on the free ant
    # (session 28) into its goals and its policy input.
    "no_anti_input": {"ppo": {"policy_anti_goal": False}},
    # Issue 14: `sr` updates once per episode (25× fewer gradient steps per env step than
    # rerl_ppo's update every 20 steps at T = 500, ALGORITHM §15); 16 epochs instead of 4 is
    # 4× its gradient steps on the same batch: do more epochs close its gap?
    "epochs16": {"ppo": {"num_updates_per_batch": 16}},
    # No global gradient clip (brax's ant default) on the committed config: on ant_maze
    # rerl_ppo (CPU, B = 64, session 33's review) the value gradient's norm (90–2,700 against
    # the policy's 2.6–6.9) set the one clip over both networks, so every minibatch was scaled
    # by ≈ 1e-3 and the clip reweighted minibatches by 1/‖value gradient‖.
    "noclip": {"hp": {"ppo": {"max_grad_norm": float("inf")}}},
    # A control cost c·‖a‖² on PPO's step reward (hp.ppo.action_cost, session 36): under
    # `dense` the free ant's eval success stays at 0.77–0.84 with success + flipped ≈ 0.93–1.00,
    # so the gap to 0.9 is falls. Does a gentler gait fall less without stopping the walk?
    # (brax's ant pays 0.5·‖a‖² beside a healthy reward of 1 a step; ours pays −d(s, g).)
    "cost005": {"hp": {"ppo": {"action_cost": 0.05}}},
    "cost01": {"hp": {"ppo": {"action_cost": 0.1}}},
    # motion1, motion5 (session 40): the torso's v_z² and roll/pitch rate² cost every step
    # (hp.ppo.hop_cost, tilt_cost; legged_gym's lin_vel_z and ang_vel_xy penalties, weights 2.0
    # and 0.05 per second, 40:1). The free ant's plateau falls start as fast hops (session 38:
    # the torso 0.5 m higher and twice as fast in the 0.5 s before one) and a price on the fall
    # itself did not move them (pen2, pen5): this prices the hop at every step it happens.
    # Scale: −d(s, g) pays a step's progress at v m/s in every later step, ≈ 0.05·v/(1−γ) =
    # 2.5·v at γ 0.98, against legged_gym's ≈ 0.05 a step for tracking its command, so its
    # weights per step (0.1, 0.0025 at dt 0.05) are ≈ 50× smaller than ours would need to be
    # as strong: motion5 is that (5, 0.125: a walk at v_z 0.2 pays 0.2 a step, a hop at 1.5
    # pays 11), motion1 a fifth of it, motion02 a 25th. On the CPU (session 40, B = 64, one
    # seed) motion5 stopped the walk: its policy's entropy fell to −0.6 by 0.58 M env steps
    # (ref 3.1) and its final distance stayed at 3.8 to 1.76 M (ref 3.0).
    "motion02": {"hp": {"ppo": {"hop_cost": 0.2, "tilt_cost": 0.005}}},
    "motion1": {"hp": {"ppo": {"hop_cost": 1.0, "tilt_cost": 0.025}}},
    "motion5": {"hp": {"ppo": {"hop_cost": 5.0, "tilt_cost": 0.125}}},
    "cost02": {"hp": {"ppo": {"action_cost": 0.2}}},
    # The same question from two other sides (session 37). In session 36's free-ant run the
    # policy's entropy rose over training (1.33 -> 1.52) with its training falls (terminated
    # 0.20 -> 0.28 of episodes) and its eval flips (0.13 -> 0.21), at an approx KL of 0.09-0.14
    # per update: the entropy bonus at brax's 1e-2 may keep the gait noisy. ent1e3: a tenth.
    # zmax1: brax's healthy height range top, 1.0 instead of 2.0, so a hop that high ends the
    # episode in training and in the eval (stricter: 3-5% of the eval falls were hops past 2.0).
    "ent1e3": {"hp": {"ppo": {"entropy_cost": 1e-3}}},
    "zmax1": {"env_kwargs": ["healthy_z_max=1.0"]},
    # kl01 (session 38): the learning rate adapted to a KL of 0.01 per update
    # (ppo.lr_schedule adaptive_kl, rsl_rl's schedule for legged robots). In session 36's
    # free-ant run the approx KL was 0.09-0.14 with 16% of samples clipped (CPU, B = 128:
    # 0.09-0.14 and 40%), where PPO's usual is ≈ 0.01-0.02: a policy that moves this far per
    # update may keep stepping into gaits that fall. kl01_after: the same with the normaliser
    # folded after each update (what the CPU run of session 38 measured; there the update
    # starts from the collecting policy, so the KL from the start is the KL from behaviour).
    "kl01": {"ppo": {"lr_schedule": "adaptive_kl"}, "hp": {"ppo": {"desired_kl": 0.01}}},
    "kl01_after": {"ppo": {"lr_schedule": "adaptive_kl", "normaliser_update": "after"},
                   "hp": {"ppo": {"desired_kl": 0.01}}},
    # pen2, pen5 (session 39): a fall costs p more per step after it (TrainConfig.
    # terminal_penalty). Under `dense` V_fail = −d(s_0, g)/(1−γ) is the ant standing at its start
    # forever, so a fall early on forfeits only the progress a walk would make: ≈ 0.05·v·γ/(1−γ)²
    # ≈ 120·v at γ = 0.98, v the walk's speed (m/s), which is also what a faster start gains
    # per m/s. A start at 1.7 m/s instead of 0.9 (the fallen and the upright episodes of
    # session 38's fall anatomy) pays if it adds less than ≈ 0.5 to the chance of a fall.
    # p adds p/(1−γ) = 50·p to a fall's cost (at v ≈ 0.9: p = 2 ≈ 1.9×, p = 5 ≈ 3.3×).
    "pen2": {"terminal_penalty": 2.0},
    "pen5": {"terminal_penalty": 5.0},
    # b4096 (session 39): 4× the envs with the committed settings otherwise, 32 minibatches
    # instead of 16: 81,920 env steps an update in minibatches of 2,560 and 128 Adam steps
    # (brax's ant: 327,680 in minibatches of 10,240, 128 steps), against ref's 20,480 in 1,280
    # and 64. At the plateau (≈ 0.82, session 39) neither a fall penalty nor brax's hop height
    # changed the falls (0.10-0.23 of eval episodes, hops in the first 3 s): a larger batch?
    # Since session 39 it is free_ant's PPO config (its on_policy object) and since session 40
    # ant_maze's (0.211 ± 0.041 against 0.123 ± 0.009 over the last 2 of 14.4 minutes, an H100
    # shared 3 ways), so on both ants it equals ref; b1024 is the config before on both.
    "b4096": {"num_envs": 4096, "ppo": {"num_minibatches": 32}},
    "b1024": {"num_envs": 1024, "cpu_num_envs": 16, "ppo": {"num_minibatches": 16},
              "total_env_steps": 20_000_000},
    # anneal200m (session 39): RERL's temperature ι falls from 1.0 to 0.01 over the config's
    # total_env_steps (ALGORITHM §4), 20 M on ant_maze: a GPU run passes that in ≈ 3 minutes
    # (174 s in session 36), so a 30-minute run selects regions at ι = 0.01 for nine tenths of
    # it. 200 M spreads the anneal over about 30 minutes of a run sharing the card 2 ways
    # (session 36's rate; ≈ 50 minutes shared 4 ways).
    "anneal200m": {"total_env_steps": 200_000_000},
    # Since session 40 ant_maze's PPO config runs 200 M env steps (at 4096 envs 20 M took 132 s
    # on a card shared 3 ways, ≈ 45 s alone, and reached 0.05), so there anneal200m equals ref
    # and anneal20m is the anneal before.
    "anneal20m": {"total_env_steps": 20_000_000},
    "ppo_brax": {"num_envs": 4096,
                 "ppo": {"unroll_length": 5, "unrolls_per_update": 20, "num_minibatches": 32,
                         "num_updates_per_batch": 4},
                 "hp": {"gamma": 0.97, "ppo": {"lr": 3e-4, "entropy_cost": 1e-2,
                                               "max_grad_norm": float("inf")}}},
    # The same with reward scaling 0.1 (scaled rewards ≈ −1 to −2 per step).
    # brax's recipe with the policy's initial std at 0.2 instead of ≈ 0.69 (session 22: brax's
    # init flips every free_ant env within its episode, 84–90% of env steps masked on the CPU).
    "ppo_brax_std02": {"num_envs": 4096,
                       "ppo": {"unroll_length": 5, "unrolls_per_update": 20,
                               "num_minibatches": 32, "num_updates_per_batch": 4,
                               "init_std": 0.2},
                       "hp": {"gamma": 0.97, "ppo": {"lr": 3e-4, "entropy_cost": 1e-2,
                                                     "max_grad_norm": float("inf")}}},
    # PPO without restarts within the episode (ppo.restart_on_terminal, on since session 23):
    # a fallen ant's steps after its terminal are masked for the rest of the episode.
    "no_restart": {"ppo": {"restart_on_terminal": False}},
    "ppo_brax_no_restart": {"num_envs": 4096,
                            "ppo": {"unroll_length": 5, "unrolls_per_update": 20,
                                    "num_minibatches": 32, "num_updates_per_batch": 4,
                                    "restart_on_terminal": False},
                            "hp": {"gamma": 0.97, "ppo": {"lr": 3e-4, "entropy_cost": 1e-2,
                                                          "max_grad_norm": float("inf")}}},
    # lr 3e-4 and the normaliser folded after each update (ppo.normaliser_update, session 23):
    # on the CPU (free_ant, B = 64, 4 minibatches) the falls per episode dropped to ≈ 0.8 and
    # eval success rose to 0.11–0.17 by 1.28 M steps (seed 0; seed 1 0.01–0.03, and folded
    # before 0.02 and 0.08). The ants' configs have lr 3e-4 since then: there it is "after" alone.
    "lr3e4_after": {"hp": {"ppo": {"lr": 3e-4}}, "ppo": {"normaliser_update": "after"}},
    "ppo_brax_rs01": {"num_envs": 4096,
                      "ppo": {"unroll_length": 5, "unrolls_per_update": 20,
                              "num_minibatches": 32, "num_updates_per_batch": 4},
                      "hp": {"gamma": 0.97, "ppo": {"lr": 3e-4, "entropy_cost": 1e-2,
                                                    "max_grad_norm": float("inf"),
                                                    "reward_scaling": 0.1}}},
    # point_nd's dimension N (its config's is 2): issue 16's N = 2..6 as one process running
    # ref, n3, ..., n6 one after the other (gpu_learning.sh's "ref+n3+n4+n5+n6").
    **{f"n{n}": {"env_kwargs": [f"n_dims={n}"]} for n in range(3, 7)},
    # ... with a chunk of one iteration (0.1 M env steps at B = 1024), so that an eval after
    # every chunk (--eval-every-s 0) resolves the first 0.1-0.6 M steps, where session 27's
    # GPU grid (0.2-1.2 M) had every method at 1.0 for N >= 4.
    **{f"n{n}_c1": {"env_kwargs": [f"n_dims={n}"], "iterations_per_chunk": 1}
       for n in range(2, 7)},
}
LEVELS = (0.5, 0.8)  # eval success levels timed (t→level)
MARKS_MIN = (10, 30)  # wall-clock marks (minutes) at which success is read off the curve
LAST_WINDOW_S = 120.0  # the run's last seconds whose evals are averaged per seed ("last 2 min")


PRINT_METRICS = ("grad_norm,approx_kl,clip_fraction,critic_loss,td_loss,q_mean,value_mean,"
                 "action_sq,hop_sq,tilt_sq,entropy,lr")
"""What learning_speed.py prints of each chunk's training metrics: the learner's health (PPO's
gradient norm before its clip, KL and clip share; the critics' loss and mean value) and PPO's
mean ‖a‖² (the torque its gait uses, `hp.ppo.action_cost`), the torso's mean v_z² and
ω_x² + ω_y² (how much the gait hops and tips, `hp.ppo.hop_cost`, `tilt_cost`), its policy's
entropy and its learning rate (which `hp.ppo.desired_kl` adapts)."""


class InputError(Exception):
    """Bad command-line input: a one-line message, exit code 2."""


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    overrides: dict
    cfg: object  # rerl_jax.config.TrainConfig


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="point_maze")
    parser.add_argument("--method", default=None,
                        help="method of every variant unless it sets its own (default: the "
                             "config's)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per variant, one sweep")
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="wall-clock budget of each variant (compile not counted)")
    parser.add_argument("--eval-every-s", type=float, default=30.0,
                        help="evaluate after the first chunk this long after the last eval "
                             "(0: after every chunk)")
    parser.add_argument("--num-envs", type=int, default=None,
                        help="B of every variant unless it sets its own (default: the config's; "
                             "cpu_num_envs on a CPU)")
    parser.add_argument("--variants", default="ref",
                        help=f"comma list of built-in variants ({', '.join(VARIANTS)}); '' for "
                             "none")
    parser.add_argument("--variant-json", action="append", default=[], metavar="NAME=JSON",
                        help="a variant defined here, e.g. 'g99={\"hp\": {\"gamma\": 0.99}}'; "
                             "repeatable; run after --variants")
    parser.add_argument("--out", default=None,
                        help="output folder (default runs/learning-speed-<env>-<time>)")
    parser.add_argument("--barrier", default=None, metavar="DIR",
                        help="processes sharing one GPU start training together: each marks "
                             "DIR once compiled and waits for --barrier-size marks (see "
                             "wait_for_peers)")
    parser.add_argument("--print-metrics", default=PRINT_METRICS,
                        help="comma list of training metrics (the last chunk's mean over seeds "
                             "and iterations) printed on each eval line where the learner has "
                             "them; every metric goes into learning_speed.json's curve "
                             f"(default {PRINT_METRICS})")
    parser.add_argument("--barrier-size", type=int, default=1,
                        help="how many processes meet at --barrier")
    parser.add_argument("--barrier-timeout", type=float, default=300.0,
                        help="seconds to wait at --barrier before training anyway")
    parser.add_argument("--state", default=None, metavar="DIR",
                        help="continue each variant from DIR/<variant>.npz where it is there "
                             "(learner state, curve, clock: --minutes is then the total) and "
                             "save it there when the variant ends, so a run can span several "
                             "device calls (see save_state)")
    parser.add_argument("--save-learner", action="store_true",
                        help="write each variant's final learner (networks and input "
                             "normalisers, not the optimiser's moments) to "
                             "--out/<variant>.learner.npz, for experiments/bench/"
                             "fall_anatomy.py on another machine (see save_learner)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {args.seeds}")
    if not args.minutes > 0:
        raise InputError(f"--minutes must be > 0, got {args.minutes}")
    if not args.eval_every_s >= 0:
        raise InputError(f"--eval-every-s must be >= 0, got {args.eval_every_s}")
    if args.num_envs is not None and args.num_envs < 1:
        raise InputError(f"--num-envs must be >= 1, got {args.num_envs}")
    if args.barrier_size < 1:
        raise InputError(f"--barrier-size must be >= 1, got {args.barrier_size}")
    if not args.barrier_timeout >= 0:
        raise InputError(f"--barrier-timeout must be >= 0, got {args.barrier_timeout}")
    return args


def mark_compiled(barrier: str | None) -> None:
    """Leave this process's mark at the barrier (idempotent; also on failure, so that the
    others do not wait for a process that is gone)."""
    if barrier is not None:
        Path(barrier).mkdir(parents=True, exist_ok=True)
        (Path(barrier) / f"{os.getpid()}.compiled").touch()


def wait_for_peers(args, say) -> float:
    """Mark this process compiled and wait until --barrier-size processes have (or until
    --barrier-timeout s). Returns the seconds waited.

    Why: every process then trains over the same span of the call, beside the same others, so
    the shared GPU's wall-clock is alike for all of them; none trains alone while the rest
    compile, and no compile times kernels on a GPU busy with training. (Session 22 added it for
    free_ant `rerl`'s 514 s compile on an H100, which it did not cure: that was XLA's fusion
    autotuner, switched off in rerl_jax/xla_flags.py.) The wait is not on the wall-clock
    axis."""
    if args.barrier is None:
        return 0.0
    began = time.perf_counter()
    mark_compiled(args.barrier)
    arrived = lambda: len(list(Path(args.barrier).glob("*.compiled")))  # noqa: E731
    while arrived() < args.barrier_size and time.perf_counter() - began < args.barrier_timeout:
        time.sleep(1.0)
    if arrived() < args.barrier_size:
        say(f"barrier: {arrived()} of {args.barrier_size} processes compiled after "
            f"{args.barrier_timeout:g} s; training anyway")
    return time.perf_counter() - began


def requested_variants(args) -> list[tuple[str, dict]]:
    """(name, overrides) in run order: --variants, then the --variant-json ones not named there.
    A name in --variants may be a built-in or one that --variant-json defines."""
    defined = {}
    for item in args.variant_json:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--variant-json {item!r} is not NAME=JSON")
        if name in defined:
            raise InputError(f"--variant-json {name} given more than once")
        if name in VARIANTS:
            raise InputError(f"--variant-json {name}: that name is a built-in variant; "
                             "choose another")
        try:
            overrides = json.loads(text)
        except json.JSONDecodeError as err:
            raise InputError(f"--variant-json {name}: bad JSON ({err})") from None
        if not isinstance(overrides, dict):
            raise InputError(f"--variant-json {name}: must be a JSON object of config fields, "
                             f"got {text!r}")
        defined[name] = overrides
    known = {**VARIANTS, **defined}  # disjoint: a built-in name is refused above
    named = [n.strip() for n in args.variants.split(",") if n.strip()]
    for name in named:
        if name not in known:
            raise InputError(f"unknown variant {name!r}; built-in: {', '.join(VARIANTS)} "
                             "(or define one with --variant-json NAME=JSON)")
    out = [(name, known[name]) for name in named]
    out += [(name, overrides) for name, overrides in defined.items() if name not in named]
    names = [name for name, _ in out]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise InputError(f"variant name(s) {repeated} given more than once")
    if not out:
        raise InputError("no variant to run: give --variants and/or --variant-json")
    return out


def build_variant(name: str, overrides: dict, args) -> Variant:
    """The variant's TrainConfig, checked by building its trainer (shapes, PPO arithmetic, env
    overrides) so that a bad variant fails before any variant trains."""
    import jax

    from rerl_jax.cli import env_defaults
    from rerl_jax.config import config_from_dict
    from rerl_jax.train import make_train

    if "env" in overrides:
        raise InputError(f"variant {name}: the env is --env (one env per invocation)")
    # The env's defaults for this variant's learner (its "off_policy" fields only off-policy).
    method = overrides.get("method") or args.method
    cfg = env_defaults(args.env, method, overrides.get("learner"))
    if args.method is not None:
        cfg = dataclasses.replace(cfg, method=args.method)
    if args.num_envs is not None:
        cfg = dataclasses.replace(cfg, num_envs=args.num_envs)
    try:
        cfg = config_from_dict(overrides, base=cfg, where=f"variant {name}")
        # As `rerl-jax train`: without an accelerator, the config's smaller CPU batch.
        if (args.num_envs is None and "num_envs" not in overrides
                and jax.default_backend() == "cpu"):
            cfg = dataclasses.replace(cfg, num_envs=cfg.cpu_num_envs)
        make_train(cfg)
    except (TypeError, ValueError) as err:  # ConfigError is a ValueError
        raise InputError(f"variant {name}: {err}") from None
    return Variant(name, overrides, cfg)


# --------------------------------------------------------------------------------------------
# Measuring one variant


def run_variant(variant: Variant, args, record, say) -> dict:
    """Train the variant's seeds for --minutes of wall-clock; `record(result)` after every eval.
    Returns the result dict (see `summarise`)."""
    import jax
    import numpy as np

    from rerl_jax import sweep
    from rerl_jax.rundir import config_to_dict
    from rerl_jax.types import FALL_FIELDS

    cfg, seeds = variant.cfg, args.seeds
    device = jax.devices()[0]
    result = {"name": variant.name, "overrides": variant.overrides, "method": cfg.method,
              "config": config_to_dict(cfg), "seeds": [cfg.seed + k for k in range(seeds)],
              "device_kind": device.device_kind, "budget_s": args.minutes * 60,
              "complete": False, "curve": []}
    setup = time.perf_counter()
    program = sweep.compile_sweep(cfg, seeds, devices=[device])
    trainer = program.trainer
    steps_per_chunk = trainer.steps_per_iteration * cfg.iterations_per_chunk
    result["config_env_steps"] = trainer.num_iterations * trainer.steps_per_iteration
    say(f"[{variant.name}] {cfg.env}/{cfg.method} on {device.device_kind}: {seeds} seeds x "
        f"B={cfg.num_envs}, T={trainer.env.episode_length}, {steps_per_chunk:,} env steps a "
        f"chunk per seed; compiling ...")
    init_keys, eval_keys, hps = program.place(
        sweep.stack_runs([cfg.hp] * seeds, result["seeds"], program.num_slots))
    runners = jax.block_until_ready(program.init(init_keys, hps))
    # Ahead-of-time compiles, so that no compile lands on the wall-clock axis.
    train_chunk = program.train_chunk.lower(runners, hps).compile()
    evaluate = program.evaluate.lower(runners, eval_keys, program.place(np.int32(0)),
                                      hps).compile()
    result["compile_s"] = time.perf_counter() - setup
    say(f"[{variant.name}] compiled in {result['compile_s']:.1f} s; training for "
        f"{args.minutes:g} min, evaluating every {args.eval_every_s:g} s")
    if args.barrier is not None:
        result["barrier_wait_s"] = wait_for_peers(args, say)
        args.barrier = None  # the process's later variants run alone after the others
        say(f"[{variant.name}] waited {result['barrier_wait_s']:.0f} s for the other processes "
            "to compile")

    curve, chunks, train_s, eval_s = result["curve"], 0, 0.0, 0.0
    start = time.perf_counter()
    saved = load_state(args.state, variant.name, runners, result) if args.state else None
    if saved is not None:  # go on where the saved run stopped: its clock, steps and evals
        runners, chunks, train_s, eval_s = (saved["runners"], saved["chunks"],
                                            saved["train_s"], saved["eval_s"])
        curve.extend(saved["curve"])
        result["resumed"] = [*saved["resumed"], {"wall_s": curve[-1]["wall_s"],
                                                 "env_steps": curve[-1]["env_steps"]}]
        start -= curve[-1]["wall_s"]
        result.update(summarise(curve, chunks, train_s, eval_s, seeds))  # if none is to come
        say(f"[{variant.name}] continuing from {args.state} at {curve[-1]['wall_s']:.0f} s, "
            f"{curve[-1]['env_steps']:,} env steps/seed, {len(curve)} evals")

    last_chunk = {}  # the last chunk's training metrics on the device, read only at an eval

    def eval_now():
        nonlocal eval_s
        began = time.perf_counter()
        index = program.place(np.int32(len(curve)))  # eval k uses fold_in(eval key, k)
        res = jax.device_get(evaluate(runners, eval_keys, index, hps))
        success = np.asarray(res.success_rate)
        train_means = chunk_means(jax.device_get(last_chunk), seeds)
        now = time.perf_counter()
        eval_s += now - began
        # Beside success, signals that move before it does on the ant: the mean final
        # distance to g*, the share of eval episodes that ended flipped (a terminal) and the
        # share of saturated action entries (|a| ≥ 0.95, the live steps of eval episodes).
        curve.append({"eval": len(curve), "wall_s": now - start,
                      "env_steps": chunks * steps_per_chunk,
                      "success": [round(float(s), 6) for s in success[:seeds]],
                      "final_distance": [round(float(d), 4) for d in
                                         np.asarray(res.final_distance)[:seeds]],
                      "terminated": [round(float(t), 4) for t in
                                     np.asarray(res.terminated)[:seeds]],
                      "saturation": [round(float(t), 4) for t in
                                     np.asarray(res.action_saturation)[:seeds]],
                      **{name: [_rounded(v) for v in np.asarray(getattr(res, name))[:seeds]]
                         for name in FALL_FIELDS},
                      # (seeds, K): where on the goal space it fails, for `failure_map`
                      **{name: np.round(np.asarray(getattr(res, name))[:seeds], 4).tolist()
                         for name in ("success_per_goal", "fell_per_goal")},
                      "train": train_means})
        result.setdefault("eval_goals", np.asarray(res.goals)[0].tolist())
        result.update(summarise(curve, chunks, train_s, eval_s, seeds))
        say(f"[{variant.name}] eval {len(curve) - 1:3d} | {now - start:7.1f} s | "
            f"{chunks * steps_per_chunk:>12,} env steps/seed | success "
            f"{np.mean(success[:seeds]):.3f} ± {np.std(success[:seeds]):.3f} | per seed "
            + " ".join(f"{s:.2f}" for s in success[:seeds])
            + f" | final distance {np.mean(curve[-1]['final_distance']):.2f}"
            + f" | flipped {np.mean(curve[-1]['terminated']):.2f}"
            + f" | saturated {np.mean(curve[-1]['saturation']):.2f}"
            + fall_summary(curve[-1]) + metrics_summary(train_means, args.print_metrics))
        record(result)
        return now

    last_eval = time.perf_counter() if saved is not None else eval_now()
    passed = chunks * steps_per_chunk >= result["config_env_steps"]
    budget = args.minutes * 60
    while time.perf_counter() - start < budget:
        began = time.perf_counter()
        runners, last_chunk, _ = train_chunk(runners, hps)
        # Wait for the device: the host's clock (budget, eval cadence) must follow its work.
        jax.block_until_ready(runners)
        train_s += time.perf_counter() - began
        chunks += 1
        if not passed and chunks * steps_per_chunk >= result["config_env_steps"]:
            passed = True
            say(f"[{variant.name}] passed the config's total_env_steps "
                f"({result['config_env_steps']:,}) at {time.perf_counter() - start:.0f} s: its "
                "schedules stay at their end from here")
        if time.perf_counter() - last_eval >= args.eval_every_s:
            last_eval = eval_now()
    if curve[-1]["env_steps"] != chunks * steps_per_chunk:
        eval_now()  # the final state is always evaluated
    result["complete"] = True
    result["failure_map"] = failure_map(result.get("eval_goals"), curve)
    if result["failure_map"] is not None:
        say(f"[{variant.name}] " + failure_map_line(result["failure_map"]))
    record(result)
    if args.state:
        save_state(args.state, variant.name, runners, result, chunks, train_s, eval_s)
    if args.save_learner:
        save_learner(Path(args.out_dir) / f"{variant.name}.learner.npz", runners, result)
    rate = (f"{result['env_steps_per_s']:,.0f} env steps/s (all seeds, chunks only)" if chunks
            else "no chunk finished within the budget, so no env steps/s")
    say(f"[{variant.name}] done: {chunks} chunks, {result['env_steps_per_seed']:,} env steps/seed"
        f" in {result['wall_s']:.0f} s; {rate}; evaluations {result['eval_s']:.1f} s = "
        f"{100 * result['eval_share']:.1f}% of the wall-clock")
    return result


class StateError(Exception):
    """A --state file that does not fit the variant: a one-line message, exit code 2."""


def save_state(folder: str, name: str, runners, result: dict, chunks: int, train_s: float,
               eval_s: float) -> None:
    """folder/<name>.npz (the runners' leaves, in jax.tree order) and folder/<name>.json (the
    config, seeds, curve, chunks and clock), each written whole, then renamed."""
    import jax
    import numpy as np

    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree.leaves(jax.device_get(runners))
    with open(path / f"{name}.npz.tmp", "wb") as f:
        np.savez(f, *leaves)
    (path / f"{name}.npz.tmp").replace(path / f"{name}.npz")
    meta = {"config": result["config"], "seeds": result["seeds"], "curve": result["curve"],
            "chunks": chunks, "train_s": train_s, "eval_s": eval_s,
            "resumed": result.get("resumed", []), "leaves": len(leaves)}
    (path / f"{name}.json.tmp").write_text(json.dumps(_json_safe(meta), allow_nan=False))
    (path / f"{name}.json.tmp").replace(path / f"{name}.json")


# Learner leaves that only training reads: the optimiser's moments and PPO's adaptive rate
# (session 38; a policy saved before it still loads).
OPTIMISER_LEAVES = ("opt_state", "lr_scale")


def _learner_entries(runners) -> list[tuple[str, object]]:
    """(path, leaf) of the learner's leaves that a policy needs: every leaf of
    `runners.learner` but the optimiser's (OPTIMISER_LEAVES), keyed by jax.tree_util.keystr."""
    import jax

    flat, _ = jax.tree_util.tree_flatten_with_path(runners.learner)
    entries = [(jax.tree_util.keystr(path), leaf) for path, leaf in flat]
    return [(key, leaf) for key, leaf in entries
            if not any(name in key for name in OPTIMISER_LEAVES)]


def save_learner(path: Path, runners, result: dict) -> None:
    """path (.npz): the final learner of each seed (leading axis = seeds; the sweep's padding
    slots dropped) by leaf path, and `__meta__` (JSON: config, seeds, env steps). Written whole,
    then renamed. `load_learner` puts it back into a program's runners of the same config."""
    import jax
    import numpy as np

    seeds = len(result["seeds"])
    arrays = {key: np.asarray(jax.device_get(leaf))[:seeds]
              for key, leaf in _learner_entries(runners)}
    meta = {"config": result["config"], "seeds": result["seeds"],
            "env_steps": result["curve"][-1]["env_steps"], "name": result["name"]}
    arrays["__meta__"] = np.frombuffer(json.dumps(_json_safe(meta)).encode(), np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".tmp"), "wb") as f:
        np.savez_compressed(f, **arrays)
    path.with_suffix(".tmp").replace(path)


def load_learner(path, runners):
    """(runners with the saved learner's leaves in place, meta) from a `save_learner` file.
    runners: a program's initial runners for the saved config (slots ≥ the saved seeds; the
    slots past them keep their initial leaves). StateError where a leaf is missing or its
    shape or dtype differ."""
    import jax
    import numpy as np

    with np.load(path) as data:
        saved = {key: data[key] for key in data.files}
    meta = json.loads(saved.pop("__meta__").tobytes().decode())
    keep = dict(_learner_entries(runners))
    flat, treedef = jax.tree_util.tree_flatten_with_path(runners.learner)
    leaves = []
    for key_path, leaf in flat:
        key = jax.tree_util.keystr(key_path)
        if key not in keep:
            leaves.append(leaf)
            continue
        if key not in saved:
            raise StateError(f"{path}: no saved leaf {key} (another learner or code version?)")
        value, fresh = saved[key], np.asarray(leaf)
        if value.shape[1:] != fresh.shape[1:] or value.dtype != fresh.dtype \
                or value.shape[0] > fresh.shape[0]:
            raise StateError(f"{path}: leaf {key} is {value.dtype}{list(value.shape)}, the "
                             f"program's {fresh.dtype}{list(fresh.shape)}")
        fresh = fresh.copy()
        fresh[:value.shape[0]] = value
        leaves.append(jax.device_put(fresh, leaf.sharding))
    learner = jax.tree_util.tree_unflatten(treedef, leaves)
    return runners.replace(learner=learner), meta


def check_state(folder: str, name: str, config: dict, seeds: list[int]) -> None:
    """StateError unless folder/<name>.json, where it exists, was saved for this config and
    these seeds (cheap: main runs it before anything trains)."""
    path = Path(folder) / f"{name}.json"
    if not path.exists():
        return
    try:
        meta = json.loads(path.read_text())
        same = (meta["config"] == json.loads(json.dumps(_json_safe(config)))
                and meta["seeds"] == seeds)
    except (OSError, ValueError, KeyError) as err:
        raise StateError(f"--state {folder}: {path.name} is not a saved run ({err})") from None
    if not same:
        raise StateError(f"--state {folder}: {name} was saved for another config or seeds; "
                         "run it with the same flags, or give another --state")


def load_state(folder: str, name: str, runners, result: dict) -> dict | None:
    """The saved run of this variant (save_state), placed as `runners` are; None where folder
    holds none. StateError where it was saved for another config or seeds, or its leaves do
    not fit (shapes, dtypes)."""
    import jax
    import numpy as np

    path = Path(folder)
    if not (path / f"{name}.json").exists():
        return None
    meta = json.loads((path / f"{name}.json").read_text())
    check_state(folder, name, result["config"], result["seeds"])
    fresh, treedef = jax.tree.flatten(runners)
    with np.load(path / f"{name}.npz") as data:
        leaves = [data[f"arr_{i}"] for i in range(len(data.files))]
    if len(leaves) != len(fresh) or any(
            a.shape != b.shape or a.dtype != b.dtype for a, b in zip(leaves, fresh, strict=False)):
        raise StateError(f"--state {folder}: {name}'s saved learner state does not fit this "
                         "program (another version of the code?)")
    placed = [jax.device_put(a, b.sharding) for a, b in zip(leaves, fresh, strict=True)]
    return {**meta, "runners": jax.tree.unflatten(treedef, placed)}


def summarise(curve: list[dict], chunks: int, train_s: float, eval_s: float,
              seeds: int) -> dict:
    """The variant's numbers from its curve so far (None where a level was not reached or a
    mark lies beyond the time trained)."""
    import numpy as np

    wall = curve[-1]["wall_s"]
    steps = curve[-1]["env_steps"]
    means = [float(np.mean(p["success"])) for p in curve]
    time_to = {str(level): next((p["wall_s"] for p, m in zip(curve, means, strict=True)
                                 if m >= level), None) for level in LEVELS}
    per_seed = {str(level): [next((p["wall_s"] for p in curve if p["success"][r] >= level),
                                  None) for r in range(seeds)] for level in LEVELS}
    success_at = {}
    for minutes in MARKS_MIN:
        seen = [p["success"] for p in curve if p["wall_s"] <= minutes * 60]
        success_at[str(minutes)] = (None if wall < minutes * 60 else
                                    {"mean": float(np.mean(seen[-1])),
                                     "std": float(np.std(seen[-1]))})
    # Each seed's mean over the evals of the last LAST_WINDOW_S seconds (the last eval at least).
    window = [p["success"] for p in curve if p["wall_s"] >= wall - LAST_WINDOW_S]
    window_per_seed = np.mean(np.asarray(window, dtype=np.float64), axis=0)
    last_window = {"seconds": LAST_WINDOW_S, "evals": len(window),
                   "mean": float(np.mean(window_per_seed)), "std": float(np.std(window_per_seed)),
                   "per_seed": [float(v) for v in window_per_seed]}
    final = curve[-1]["success"]
    return {"wall_s": wall, "train_s": train_s, "eval_s": eval_s,
            "eval_share": eval_s / wall if wall > 0 else 0.0, "chunks": chunks,
            "env_steps_per_seed": steps,
            "env_steps_per_s": seeds * steps / train_s if train_s > 0 else float("nan"),
            "time_to": time_to, "time_to_per_seed": per_seed, "success_at_min": success_at,
            "last_window": last_window,
            "final": {"mean": float(np.mean(final)), "std": float(np.std(final)),
                      "per_seed": final}}


# --------------------------------------------------------------------------------------------
# Outputs


def write_data(out: Path, meta: dict, results: list[dict]) -> None:
    """learning_speed.json and curves.csv (rewritten whole: both are small)."""
    from rerl_jax.types import FALL_FIELDS

    data = {**meta, "variants": results}
    tmp = out / "learning_speed.json.tmp"
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    tmp.replace(out / "learning_speed.json")  # a reader never sees half a file
    with open(out / "curves.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["variant", "method", "seed", "eval", "wall_s", "env_steps", "success",
                         "final_distance", "terminated", "saturation", *FALL_FIELDS])
        for res in results:
            for point in res["curve"]:
                for i, seed in enumerate(res["seeds"]):
                    falls = [point[name][i] for name in FALL_FIELDS]
                    writer.writerow([res["name"], res["method"], seed, point["eval"],
                                     f"{point['wall_s']:.3f}", point["env_steps"],
                                     point["success"][i], point["final_distance"][i],
                                     point["terminated"][i], point["saturation"][i],
                                     *["" if v is None else v for v in falls]])


def _rounded(value, digits: int = 4):
    """A float for the curve, None where it is NaN (the fall means when nothing fell)."""
    return round(float(value), digits) if math.isfinite(float(value)) else None


FALL_CAUSE_WORDS = {"fall_upside_down": "upside down", "fall_too_low": "too low",
                    "fall_too_high": "too high", "fall_diverged": "diverged"}


def chunk_means(metrics: dict, seeds: int) -> dict:
    """{name: float}: each training metric of a chunk ({name: (S, I)}, S ≥ seeds slots) as its
    mean over the real seeds and the chunk's iterations, NaN entries (e.g. a region not yet
    filled) left out; None where every entry is NaN."""
    import warnings

    import numpy as np

    means = {}
    for name, value in metrics.items():
        value = np.asarray(value, dtype=np.float64)[:seeds]
        with warnings.catch_warnings():  # an all-NaN metric is None, not a warning
            warnings.simplefilter("ignore", RuntimeWarning)
            means[name] = _rounded(np.nanmean(value), 6) if value.size else None
    return means


def metrics_summary(metrics: dict, names: str) -> str:
    """' | grad_norm 12.3 | approx_kl 0.011' for the names of the comma list `names` that the
    chunk's metrics have (a metric matches by its full name or its last '/' part); ''
    before the first chunk or where none is present."""
    parts = []
    for wanted in filter(None, names.split(",")):
        for name, value in metrics.items():
            if value is not None and wanted in (name, name.rsplit("/", 1)[-1]):
                parts.append(f"{name} {value:.4g}")
                break
    return "".join(f" | {part}" for part in parts)


def fall_summary(point: dict) -> str:
    """' | falls before g* 0.40 at t/T 0.31, 2.1 from g* (upside down 0.90, too high 0.10)'
    for an eval where some ant fell (evaluate.fall_stats and fall_causes, the seeds' mean;
    causes that no fall met are left out); '' where none fell (or the env never terminates)."""
    import numpy as np

    before = point.get("fell_before_success", [])
    if not before or not np.mean(before) > 0:
        return ""
    times = [t for t in point["fall_time"] if t is not None]
    where = [d for d in point["fall_distance"] if d is not None]
    causes = []
    for name, words in FALL_CAUSE_WORDS.items():  # absent in curves of older runs
        shares = [v for v in point.get(name, []) if v is not None]
        if shares and np.mean(shares) > 0:
            causes.append(f"{words} {np.mean(shares):.2f}")
    return (f" | falls before g* {np.mean(before):.2f} at t/T {np.mean(times):.2f}, "
            f"{np.mean(where):.1f} from g*" + (f" ({', '.join(causes)})" if causes else ""))


SECTORS = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")  # goal directions, 45° each, E = +x


def failure_map(goals, curve: list[dict], window_s: float = LAST_WINDOW_S) -> dict | None:
    """Where the evals of the run's last `window_s` seconds fail, by eval goal g* (K, G).

    Each curve point holds success_per_goal and fell_per_goal (seeds, K). Goals are grouped by
    the direction of g* seen from the origin (the free ant's start; 8 sectors of 45° centred on
    +x, +x+y, ...; only the first two goal coordinates) and by ‖g*‖ (bands [0, 2.5), [2.5, 5),
    [5, ∞)). Returns {"sectors": {name: {"goals", "fail", "fell"}}, "bands": {...},
    "recurrent": share of the failures (seed, goal, eval) on a (seed, goal) that failed in at
    least half the window's evals, "recurrent_if_random": the same share were each failure an
    independent draw at the window's failure rate, "evals"}; None where no point has them
    (curves saved before session 37). `fail` is 1 − success and `fell` the share that fell
    before g*, each a mean over the window's evals, seeds and the group's goals."""
    import numpy as np

    points = [p for p in curve if "success_per_goal" in p]
    if goals is None or not points:
        return None
    wall = points[-1]["wall_s"]
    window = [p for p in points if p["wall_s"] >= wall - window_s]
    fail = 1.0 - np.asarray([p["success_per_goal"] for p in window], np.float64)  # (E, S, K)
    fell = np.asarray([p["fell_per_goal"] for p in window], np.float64)
    xy = np.asarray(goals, np.float64)[:, :2]
    angle = np.degrees(np.arctan2(xy[:, 1], xy[:, 0]))
    sector = np.round(angle / 45.0).astype(int) % 8
    radius = np.linalg.norm(xy, axis=1)
    band = np.digitize(radius, (2.5, 5.0))

    def groups(index, names):
        return {name: {"goals": int(np.sum(index == k)),
                       "fail": float(fail[..., index == k].mean()),
                       "fell": float(fell[..., index == k].mean())}
                for k, name in enumerate(names) if np.any(index == k)}

    per_pair = fail.mean(axis=0)  # (S, K): each seed's failure rate on each goal
    often = per_pair >= 0.5
    total = fail.sum()
    rate, evals = fail.mean(), fail.shape[0]
    # Were failures independent draws at rate p, a (seed, goal) fails in ≥ half of the E
    # evals with the binomial tail probability; its failures' share is the tail's mean count.
    counts = np.arange(evals + 1)
    pmf = np.array([math.comb(evals, c) * rate ** c * (1 - rate) ** (evals - c) for c in counts])
    tail = counts >= evals / 2
    random_share = (float(np.sum(counts[tail] * pmf[tail]) / max(np.sum(counts * pmf), 1e-12))
                    if rate > 0 else 0.0)
    return {"evals": evals,
            "sectors": groups(sector, SECTORS),
            "bands": groups(band, ("<2.5", "2.5-5", ">=5")),
            "recurrent": float(np.sum(fail * often[None]) / total) if total > 0 else 0.0,
            "recurrent_if_random": random_share}


def failure_map_line(fmap: dict) -> str:
    """One line of `failure_map`: 'where it fails (last 4 evals): E 0.10 (fell 0.08) | ...'."""
    def cells(groups):
        return " ".join(f"{name} {g['fail']:.2f}/{g['fell']:.2f}" for name, g in groups.items())
    # Over 1 or 2 evals every goal that fails once fails in half of them, at random or not.
    recurrence = (f"failures on goals that fail in ≥ half the evals {fmap['recurrent']:.2f} "
                  f"(if independent {fmap['recurrent_if_random']:.2f})" if fmap["evals"] >= 3
                  else f"recurrence needs ≥ 3 evals in the window ({fmap['evals']} here)")
    return (f"where it fails, last {fmap['evals']} evals (fail/fell before g*): by direction "
            f"{cells(fmap['sectors'])} | by ‖g*‖ {cells(fmap['bands'])} | {recurrence}")


def _json_safe(value):
    """NaN / inf (e.g. steps/s before the first chunk) as null: strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def write_plot(out: Path, env: str, results: list[dict]) -> Path:
    """success_vs_wallclock.png: mean ± std over seeds at each eval (the seeds of a sweep share
    their eval times, so no interpolation), against wall-clock and against env steps."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for r in results:
        wall = np.array([p["wall_s"] for p in r["curve"]]) / 60
        steps = np.array([p["env_steps"] for p in r["curve"]])
        success = np.array([p["success"] for p in r["curve"]])  # (evals, seeds)
        mean, std = success.mean(1), success.std(1)
        label = f"{r['name']} ({r['method']}, {len(r['seeds'])} seeds)"
        for ax, x in zip(axes, (wall, steps), strict=True):
            (line,) = ax.plot(x, mean, marker="." if len(x) < 40 else None, label=label)
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    for ax, xlabel in zip(axes, ("wall-clock (min): chunks + evaluations, compile excluded",
                                 "env steps per seed"), strict=True):
        for level in LEVELS:
            ax.axhline(level, color="0.6", linestyle=":", linewidth=1)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("eval success (mean ± std over seeds)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env}: learning speed on {results[0]['device_kind']}", fontsize=11)
    fig.tight_layout()
    path = out / "success_vs_wallclock.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _window_cell(window: dict) -> str:
    """summarise's last_window as '0.493 ± 0.252 (4 evals)'."""
    evals = window["evals"]
    return f"{window['mean']:.3f} ± {window['std']:.3f} ({evals} eval{'s' * (evals != 1)})"


def table(results: list[dict]) -> str:
    head = ["variant", "method", "card", "seeds", "env steps/s (all seeds)", "compile s",
            *(f"t→{level}" for level in LEVELS), *(f"success@{m}min" for m in MARKS_MIN),
            f"last {LAST_WINDOW_S / 60:g} min", "final success", "env steps/seed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        times = [("not reached" if r["time_to"][str(level)] is None
                  else f"{r['time_to'][str(level)]:.0f} s") for level in LEVELS]
        marks = [("beyond budget" if r["success_at_min"][str(m)] is None else
                  f"{r['success_at_min'][str(m)]['mean']:.3f} ± "
                  f"{r['success_at_min'][str(m)]['std']:.3f}") for m in MARKS_MIN]
        cells = [r["name"] + ("" if r["complete"] else " (cut short)"), r["method"],
                 r["device_kind"], str(len(r["seeds"])),
                 f"{r['env_steps_per_s']:,.0f}" if r["env_steps_per_seed"] else "no chunk",
                 f"{r['compile_s']:.1f}", *times, *marks, _window_cell(r["last_window"]),
                 f"{r['final']['mean']:.3f} ± {r['final']['std']:.3f}",
                 f"{r['env_steps_per_seed']:,}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Exit code 0, 2 on bad input (one line on stderr), 130 on Ctrl-C (what was measured is
    in --out)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parse_args(argv)
        import envs

        if args.env not in envs.names():
            raise InputError(f"unknown env {args.env!r}; known: {', '.join(envs.names())}")
        variants = [build_variant(name, overrides, args)
                    for name, overrides in requested_variants(args)]
        if args.state:
            from rerl_jax.rundir import config_to_dict

            for v in variants:
                check_state(args.state, v.name, config_to_dict(v.cfg),
                            [v.cfg.seed + k for k in range(args.seeds)])
        out = Path(args.out or f"runs/learning-speed-{args.env}-{time.strftime('%Y%m%d-%H%M%S')}")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"cannot create --out {out}: {err.strerror or err}") from None
        args.out_dir = str(out)
    except (InputError, StateError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    import jax
    import jaxlib

    from rerl_jax.rundir import provenance

    say = lambda text: print(text, flush=True)  # noqa: E731
    device = jax.devices()[0]
    meta = {"jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "device_kind": device.device_kind, "platform": device.platform,
            "env": args.env, "seeds": args.seeds, "minutes_per_variant": args.minutes,
            "eval_every_s": args.eval_every_s, "levels": list(LEVELS),
            "marks_min": list(MARKS_MIN), "provenance": provenance(["learning_speed.py", *argv])}
    say(f"learning speed: {args.env}, variants {', '.join(v.name for v in variants)}; "
        f"{device.platform} ({device.device_kind}), jax {jax.__version__}; out {out}")
    results: list[dict] = []

    def record(current: dict) -> None:
        write_data(out, meta, [_json_safe(r) for r in [*results, current]])

    try:
        for variant in variants:
            results.append(run_variant(variant, args, record, say))
            # The next variant gets the device to itself: drop this one's compiled programs.
            gc.collect()
            jax.clear_caches()
    except KeyboardInterrupt:
        print(f"interrupted; what was measured is in {out}", file=sys.stderr)
        return 130
    except StateError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        mark_compiled(args.barrier)  # a process that failed before its mark frees the others
    write_plot(out, args.env, results)
    say(f"\nlearning speed: {args.env}, {args.minutes:g} min a variant, eval every "
        f"{args.eval_every_s:g} s; wall-clock = chunks + evals, compile excluded\n"
        + table(results) + f"\nwrote {out}/learning_speed.json, curves.csv, "
        "success_vs_wallclock.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
