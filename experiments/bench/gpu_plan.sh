#!/usr/bin/env bash
# The open GPU measurements of issues 11-16 as two calls of at most ~9.5 minutes each, so a
# session that gets a device machine spends it on figures, not on typing. Run from the
# repository root on the GPU machine, after the pip line of docs/PERFORMANCE.md.
#
#   bash experiments/bench/gpu_plan.sh bench      # GPU alone: throughput vs .ref/, kernels, GAN cost
#   bash experiments/bench/gpu_plan.sh learning   # the ants: 8 learning runs sharing the GPU
#   MINUTES=3 bash experiments/bench/gpu_plan.sh learning   # shorter runs (default 4.5 min)
#   bash experiments/bench/gpu_plan.sh short      # ~9.5 min: rerl throughput vs .ref/ (the sampler
#                                                 # fix), kernels, GAN, auction, her (ran in
#                                                 # session 26, H100: 3.5 min)
#
# Next, in this order (session 41, one H200: ant_maze's rerl_ppo alone reached 0.438 at 12.4
# minutes, still rising, and fails every far-arm goal with x < 8 by standing at the wall below
# it — which, by shaping_optimum.py, is worth more than the walk round under `dense` at γ 0.98
# for 30 of the 112 eval goals, 12 at 0.99, 1 at 0.995; on the free ant the hop and tip costs
# cut the hops, not the falls, and learned slower): ENV=ant_maze METHOD=rerl_ppo
# VARIANTS=ref,gamma099,gamma995 `alone` across two calls (STATE=runs/amaze3, MINUTES=7.4
# then 14.4; eq2_gamma995 and reward_geodesic, the map's distance, are the next pair), then
# `ppo_falls` with VARIANTS=ref,ent1e3,gamma099 (STATE=runs/falls2, 6.5 then 13; motion02 and
# motion1 ran in s41), then ENV=ant_maze METHOD=rerl_ppo VARIANTS=ref `alone` for the longest
# a session allows (≈ 23 minutes in three calls) with `sr` beside it,
# `maze_long` across calls (STATE=runs/maze, 7, 14, 21: issue 14's
# 30-minute ant_maze target under `dense`, sr at the same budget, and issue 12's her), then
# ENV=ant_maze METHOD=her VARIANTS=ref,gstats_achieved alone across calls (MINUTES=7 then 14,
# STATE=runs/gstats: ant_maze's goal statistics from
# trained goals, session 33, against the rule before), `pair` across two or three calls
# (STATE=runs/pair, issue 13's same-call time to 0.8), ppo_long, then ENV=ant_maze METHOD=rerl_ppo VARIANTS=ref,noclip (PPO's
# global clip, set by the value gradient: under Adam only a reweighting of minibatches, and on
# the CPU the free ant's first 0.6 M steps were the same without it, session 34), goalgan_alone,
# ppo_ants; and once, two MINUTES=2 runs of the same seeds with XLA_FLAGS holding
# --xla_gpu_deterministic_ops=true (session 35 found runs of the same seeds apart by 8.7 M env
# steps): do they then give the same curve, and at what env steps/s against the flag off?
# The eval lines now end with each chunk's training metrics (grad norm, KL, losses).
# gpu_learning.sh writes $OUT/results.tgz itself (every process's log, curves.csv,
# learning_speed.json): do not archive $OUT again after it (session 32 overwrote that archive
# so, and kept only learning.txt's eval lines).
# (Ran: baselines_ants, baselines_points in session 27 on an H100; ppo_sparse, issue13 (= the
# ablation13 and point_nd_fine jobs in one call), alone in session 28 on an H100; ants_long,
# VARIANTS=restart alone and the restarts of rerl in session 29 on an H200; alone to 11 minutes
# in two calls, MINUTES=6 ants_restart, MINUTES=2.5 ppo_ref in session 30 on an H200;
# MINUTES=5 ppo_long with point_nd6's N = 6 pair, and her alone 3.2 min in session 31 on an
# H100; METHOD=rerl alone to 11 minutes in two calls and METHOD=rerl_ppo MINUTES=7 alone in
# session 32 on an H200; METHOD=rerl_ppo MINUTES=6.5 alone, then VARIANTS=ref,ppo_gstats_achieved
# MINUTES=4 and session 32's tree beside today's in session 35 on an H200; METHOD=rerl_ppo
# VARIANTS=dense alone to 11 minutes in two calls, VARIANTS=ref,dense SEEDS=5 MINUTES=6.5 and
# ENV=ant_maze VARIANTS=ref,dense MINUTES=3.5 in session 36 on an H100; ppo_falls
# to 6.5 then 13 minutes (STATE=runs/falls) on an H200 and MINUTES=3.2 ppo_batch on an H100
# in session 39; STATE=runs/alone METHOD=rerl_ppo MINUTES=6.5 alone and ENV=ant_maze
# METHOD=rerl_ppo VARIANTS=ref,b4096,anneal200m alone to 7.4 then 14.4 minutes
# (STATE=runs/amaze) on an H100 in session 40; VARIANTS=ref,motion02,motion1 ppo_falls to 7.4
# minutes (STATE=runs/falls) and ENV=ant_maze METHOD=rerl_ppo VARIANTS=ref alone to 7.4 then
# 12.4 minutes (STATE=runs/amaze2) on an H200 in session 41.)
#   bash experiments/bench/gpu_plan.sh ants_restart  # restarts (free_ant's default since session
#                                                 # 29) on ant_maze; free_ant her with restarts
#                                                 # and a small fall penalty or ε 0.1
#   bash experiments/bench/gpu_plan.sh ppo_ref    # issue 14: rerl_ppo beside brax's own PPO
#                                                 # on g* (brax_ppo_reference.py), both ants
#   METHOD=rerl bash experiments/bench/gpu_plan.sh alone  # free_ant rerl alone, 7 min
#   bash experiments/bench/gpu_plan.sh ants_long  # free_ant her: as committed, a fall penalty,
#                                                 # restarts; rerl beside them, 7 min
#   bash experiments/bench/gpu_plan.sh ppo_long   # rerl_ppo (+ paper; ant_maze + share100) and goalgan, both ants, 7 min
#   bash experiments/bench/gpu_plan.sh point_nd6  # issue 13: N = 6 on the fine grid; rerl_ppo N = 2..6;
#                                                 # point_maze rerl literal (every paper reading back)
#   bash experiments/bench/gpu_plan.sh issue13    # ablation13 + point_nd_fine as one call (12 processes)
#   bash experiments/bench/gpu_plan.sh ant        # the ants: HER's ε = 0.3 against 0 and 0.1
#   bash experiments/bench/gpu_plan.sh alone      # free_ant her alone, 7 min (issue 12's target;
#                                                 # METHOD=, VARIANTS= pick another run)
#   MINUTES=6.5 STATE=runs/alone bash experiments/bench/gpu_plan.sh alone, then in the next call
#   MINUTES=11 STATE=runs/alone bash experiments/bench/gpu_plan.sh alone  # past 10 minutes in two
#                                                 # calls (the second goes on from the first)
#   STATE=runs/pair MINUTES=7 bash experiments/bench/gpu_plan.sh pair  # free_ant her + rerl
#                                                 # side by side (issue 13), then 14, 20
#   STATE=runs/maze MINUTES=7 bash experiments/bench/gpu_plan.sh maze_long  # ant_maze her,
#                                                 # rerl_ppo, sr, goalgan side by side, then 14, 21
#   bash experiments/bench/gpu_plan.sh rerl_ants  # rerl, rerl_ppo on the ants beside her
#   bash experiments/bench/gpu_plan.sh ppo_ants   # rerl_ppo with and without restarts, sr
#   STATE=runs/falls MINUTES=7 bash experiments/bench/gpu_plan.sh ppo_falls  # free_ant rerl_ppo:
#                                                 # fall penalty, hop height (then 14; ran s39)
#   bash experiments/bench/gpu_plan.sh ppo_batch  # free_ant rerl_ppo: B = 1024 against 4096 (ran s39)
#   bash experiments/bench/gpu_plan.sh mixed      # her ε 0.3 vs 0, rerl, rerl_ppo restarts: one call
#   bash experiments/bench/gpu_plan.sh restarts   # her, rerl with off-policy restarts vs committed
#   bash experiments/bench/gpu_plan.sh ppo_sparse     # rerl_ppo under the sparse reward, goalgan, sr
#   bash experiments/bench/gpu_plan.sh goalgan_alone  # free_ant goalgan alone, 7 min
#   bash experiments/bench/gpu_plan.sh point_nd_fine  # issue 13: point_nd N = 2..6, an eval every 0.1 M steps
#   bash experiments/bench/gpu_plan.sh ablation13     # issue 13: point_maze rerl, one paper reading back at a time
#   bash experiments/bench/gpu_plan.sh baselines_ants    # hgg, goalgan beside her, rerl on the ants
#   bash experiments/bench/gpu_plan.sh baselines_points  # the same on point_maze, point_nd N = 2..6
#   bash experiments/bench/gpu_plan.sh point      # point_maze: her, rerl readings, hgg,
#                                                 # goalgan (8 runs, ~7.5 min)
#
# `bench` compares this tree's training throughput with the tree in .ref/ (the commit before
# the plug-in refactor of issue 11; make it on the CPU machine with
#   git archive 926a3ba rerl_jax envs experiments pyproject.toml | tar -x -C .ref
# and carry [".whl", ".ref"]), then times HGG's assignment (issue 15) and GoalGAN's GAN step
# (issue 16); `short` adds assignment.py (the auction on four cost structures, against .ref's).
# Every step has its own time limit; logs go to $OUT (or ./gpu-logs).
set -u
out=${OUT:-gpu-logs}; mkdir -p "$out"; out=$(cd "$out" && pwd)
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
# The flag rerl_jax sets on import (rerl_jax/xla_flags.py), here for .ref/'s tree too: both sides
# of a comparison compile with the same XLA options.
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_experimental_enable_fusion_autotuner=false"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/gpu.txt"

learn() {  # gpu_learning.sh with these jobs, its output in $out/learning.txt; print the table rows
  bash experiments/bench/gpu_learning.sh "$@" > "$out/learning.txt" 2>&1
  grep -E "^\| [a-z]" "$out/learning.txt" | grep -v "^| variant" | cut -c1-320
}
case "${1:-}" in
  bench)
    tp="experiments/bench/train_throughput.py --env ant_maze --batch-sizes 4096 --variants rerl,rerl_ppo --timeout 100"
    timeout 210 python3 $tp > "$out/throughput_new.txt" 2>&1
    if [ -d .ref ]; then
      (cd .ref && timeout 210 python3 $tp > "$out/throughput_ref.txt" 2>&1)
    else
      echo "no .ref/: the reference tree was not carried" > "$out/throughput_ref.txt"
    fi
    timeout 90 python3 experiments/bench/kernels.py --no-naive --repeats 5 > "$out/kernels.txt" 2>&1
    timeout 60 python3 experiments/bench/goalgan_cost.py --env point_maze --num-envs 1024 \
      --json "$out/goalgan_cost.json" > "$out/goalgan_cost.txt" 2>&1
    for f in throughput_new throughput_ref kernels goalgan_cost; do
      echo "== $f"; grep -E "^\||share|error" "$out/$f.txt" | tail -12
    done
    ;;
  short)
    # Session 25 measured (H200) rerl_ppo level with .ref/ and rerl at 0.74x, traced to the
    # sampler's rolled searchsorted (docs/PERFORMANCE.md §3d); first the fix's check, then
    # the kernels (sample in a scan; the auction at 1 and 8 rounds per check), the GAN step
    # (45 s was too short for its compile in session 25), the auction's cases, her.
    tp="experiments/bench/train_throughput.py --env ant_maze --batch-sizes 4096 --chunks 2 --timeout 100"
    timeout 120 python3 $tp --variants rerl > "$out/throughput_new.txt" 2>&1
    (cd .ref && timeout 120 python3 $tp --variants rerl > "$out/throughput_ref.txt" 2>&1)
    timeout 100 python3 experiments/bench/kernels.py --no-naive --repeats 5 \
      --rounds-per-check 1,8 > "$out/kernels.txt" 2>&1
    timeout 110 python3 experiments/bench/goalgan_cost.py --env point_maze --num-envs 1024 \
      --iterations 2 --repeats 2 --json "$out/goalgan_cost.json" > "$out/goalgan_cost.txt" 2>&1
    timeout 50 python3 experiments/bench/assignment.py --cases constant,valid50,clusters,hgg \
      --ref .ref --ref-max-rounds 50 > "$out/assignment.txt" 2>&1
    timeout 80 python3 $tp --variants her >> "$out/throughput_new.txt" 2>&1
    for f in throughput_new throughput_ref kernels goalgan_cost assignment; do
      echo "== $f"; grep -E "^\||share|error|^  " "$out/$f.txt" | tail -24
    done
    ;;
  learning)
    # Issue 12 (the ant: the committed config against the ant envs as they were, ref_old_ant,
    # and 5x the replay, ddpg_r20), rerl on the free ant as committed (HER's reward since
    # session 21) and under Eq. 2 (eq2), 14 (PPO on the ant at brax's recipe). 8 processes sharing the GPU (more compile
    # for minutes on the 16 CPU cores: session 21), $MINUTES (default 4.5) minutes each, 3 seeds.
    m=${MINUTES:-4.5}
    bash experiments/bench/gpu_learning.sh \
      "free_ant her ref,ref_old_ant,ddpg_r20 $m" "free_ant rerl ref,eq2 $m" \
      "free_ant rerl_ppo ppo_brax $m" "ant_maze her ref,ref_old_ant $m" > "$out/learning.txt" 2>&1
    tail -60 "$out/learning.txt"
    ;;
  ant)
    # Issue 12 (session 22): around a zero actor HER's uniform random actions (ε = 0.3) end 91%
    # of the free ant's episodes by a flip and leave 38% of env steps live (ant_exploration.py); rand0
    # and rand01 take ε to 0 and 0.1, for her and rerl, the committed configs beside them.
    # 8 processes that start training together, $MINUTES (default 4.5) each, 3 seeds.
    m=${MINUTES:-4.5}
    learn \
      "free_ant her ref,rand0,rand01 $m" "free_ant rerl ref,rand0 $m" \
      "ant_maze her ref,rand0 $m" "ant_maze rerl rand0 $m"
    ;;
  alone)
    # Issue 12's target as it is set: free_ant `her`, the committed config, alone on the GPU
    # for $MINUTES (default 7, so that compile + training fit one 600 s call), 3 seeds;
    # METHOD (default her) and VARIANTS (default ref; a comma list runs them side by side, no
    # longer alone) pick another run, e.g. METHOD=rerl for issue 13's time to 0.8 on the ant;
    # ENV (default free_ant) another env, e.g. ENV=ant_maze for issue 12's 30-minute target.
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn "${ENV:-free_ant} ${METHOD:-her} ${VARIANTS:-ref} $m"
    grep eval "$out/learning.txt" | cut -c1-320
    ;;
  pair)
    # Issue 13's ant target in one call: free_ant her and rerl side by side on the card, 3 seeds
    # each, so time to 0.8 compares within a call (session 32 had rerl alone at 457 s against
    # session 30's her alone at 553 s: two sessions, within their measured spread). Two processes
    # sharing the card take ≈ 2× the wall-clock to 0.8, so run it with STATE=runs/pair across
    # calls on the warm machine, MINUTES the total (e.g. 7, then 14, then 20).
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn "free_ant her ref $m" "free_ant rerl ref $m"
    grep eval "$out/learning.txt" | cut -c1-320
    ;;
  maze_long)
    # Issues 12 and 14 on ant_maze, whose targets are 0.8 within 30 minutes: her, rerl_ppo, sr
    # (issue 14: rerl_ppo ahead of sr at the same budget) and goalgan (the best ant_maze learner
    # of session 31) side by side, with STATE=runs/maze across calls (MINUTES the total, e.g. 7,
    # 14, 21). Four processes share the card, so each gets about a quarter of what a run alone
    # would in the same wall-clock; the comparison between them is at an equal budget.
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn "ant_maze her ref $m" "ant_maze rerl_ppo ref $m" "ant_maze sr ref $m" \
      "ant_maze goalgan ref $m"
    grep eval "$out/learning.txt" | cut -c1-320
    ;;
  rerl_ants)
    # rerl on the ants now that it compiles on the H100 (rerl_jax/xla_flags.py): as committed
    # (HER's reward), under Eq. 2, at share 0.5; her beside it as the same call's reference;
    # rerl_ppo at brax's recipe and with the policy's initial std 0.2 (issue 14: brax's init
    # flips every free_ant env, 84–90% of env steps masked on the CPU). 8 processes, $MINUTES
    # (default 4.5) each.
    m=${MINUTES:-4.5}
    learn \
      "free_ant rerl ref,eq2,share50 $m" "free_ant her ref $m" "ant_maze rerl ref $m" \
      "ant_maze her ref $m" "free_ant rerl_ppo ppo_brax,ppo_brax_std02 $m"
    ;;
  mixed)
    # One call for the ants when device time is short (session 23): her's ε = 0.3 against 0
    # on both ants, rerl as committed, rerl_ppo with restarts: committed (lr 3e-4 on the ants
    # since session 23), with the normaliser folded after each update, and at brax's recipe. 8 processes, $MINUTES
    # (default 4.5) each.
    m=${MINUTES:-4.5}
    learn \
      "free_ant her ref,rand0 $m" "free_ant rerl ref $m" \
      "free_ant rerl_ppo ref,lr3e4_after,ppo_brax $m" "ant_maze her ref,rand0 $m"
    ;;
  restarts)
    # Issue 12 (session 24): off-policy restarts (restart_on_terminal: a fallen ant goes on from
    # its episode's start, every life replayed) for her, with HER's ε = 0.3 and with ε = 0, and
    # for rerl, the committed configs beside them as this call's reference. 8 processes,
    # $MINUTES (default 4.5) each.
    m=${MINUTES:-4.5}
    learn \
      "free_ant her ref,restart,restart_rand0 $m" "free_ant rerl ref,restart $m" \
      "ant_maze her ref,restart,restart_rand0 $m"
    ;;
  ppo_falls)
    # Issue 14's free-ant target: under `dense` rerl_ppo levels at ≈ 0.8 and nearly every
    # failed eval episode is a fall (success + flipped 0.93-1.00, session 36). The committed run
    # against brax's healthy height top of 1.0 (zmax1: the hop that starts a fall ends the
    # episode there) and a fall penalty of 2 and 5 per step after it (pen2, pen5: under `dense`
    # V_fail = −d(s_0, g)/(1−γ) only forfeits the progress a walk would make, about what a
    # faster start gains, learning_speed.py's comment): which falls less without walking
    # slower? 4 processes, 3 seeds each; STATE=runs/falls across calls, MINUTES the total
    # (e.g. 7, then 14). learning.txt cuts its lines before the training metrics, so the eval
    # lines (with action_sq, the gait's mean ‖a‖²) are read back from the processes' logs.
    # (cost005 and penalty1 were in this job until session 37: c = 0.1 walked slower on the
    # CPU; cost02 until session 38; kl01 (the rate fell to 1e-5 on the CPU and the ant stood)
    # until session 39; zmax1, pen2, pen5 ran in session 39 at B = 1024 and left the plateau.)
    # Since session 40 (B = 4096 alone on an H100: 0.867 at 71 s, 0.883 at 210 s, then 0.80-0.84
    # with falls rising from 0.10 to 0.18) the GPU-unmeasured levers on how the ant walks: a
    # price on the hop and the tip at every step (motion02, motion1: hp.ppo.hop_cost and
    # tilt_cost, legged_gym's penalties; learning_speed.py's comment has the scale; motion5
    # stopped the walk on the CPU), a smaller entropy bonus (ent1e3: 1e-3 against 1e-2) and
    # γ 0.99 (gamma099: a fall 40 steps in is discounted by 0.67 instead of 0.45). The eval
    # lines carry hop_sq and tilt_sq, the
    # batch's mean v_z² and ω_x² + ω_y² (cost005, a control cost, waits: on the CPU it walked
    # slower). 3 processes, 3 seeds each.
    # SAVE_LEARNER: the final policies come back in results.tgz, for fall_anatomy.py on the CPU.
    # Session 41 (H200, shared 3 ways, 7.4 min) ran ref,motion02,motion1: the costs cut hop_sq
    # 2-4x and the falls barely (flipped 0.088 / 0.083 / 0.060) and reached 0.8 later (153 /
    # 230 / 419 s), so they left the default.
    # VARIANTS (default ref,ent1e3,gamma099) and MAX_LIMIT_S (default 580) fit
    # it to a shorter call. Since session 39 every variant here runs at the free ant's B = 4096
    # (session 39 ran its variants at 1024).
    m=${MINUTES:-7}
    SAVE_LEARNER=1 MAX_LIMIT_S=${MAX_LIMIT_S:-580} \
      learn "free_ant rerl_ppo ${VARIANTS:-ref,ent1e3,gamma099} $m"
    tar xzf "$out/results.tgz" -O --wildcards '*.log' | grep '\] eval' | sed -E \
      's/^(\[[^]]*\] eval +[0-9]+ \| +[0-9.]+ s).*(success [0-9.]+ ± [0-9.]+).*(final distance [0-9.]+).*(flipped [0-9.]+).*(action_sq [0-9.e+-]+).*(hop_sq [0-9.e+-]+).*(tilt_sq [0-9.e+-]+).*(entropy [0-9.e+-]+).*/\1 | \2 | \3 | \4 | \5 | \6 | \7 | \8/' \
      | cut -c1-220
    tar xzf "$out/results.tgz" -O --wildcards '*.log' | grep 'where it fails' | cut -c1-400
    ;;
  ppo_batch)
    # Issue 14's free ant: B = 1024 (b1024, the config before session 39) against the committed
    # 4096 envs and 32 minibatches (ref; learning_speed.py's b4096 comment), 2 processes, 3
    # seeds each, $MINUTES (default 3.3) each. Session 39 ran it as ref,b4096 before the config
    # changed: 0.920 ± 0.008 at 185 s against 0.840 ± 0.037 at 168 s, one H100 shared.
    m=${MINUTES:-3.3}
    SAVE_LEARNER=1 learn "free_ant rerl_ppo b1024,ref $m"
    tar xzf "$out/results.tgz" -O --wildcards '*.log' | grep '\] eval' | sed -E \
      's/^(\[[^]]*\] eval +[0-9]+ \| +[0-9.]+ s \| +[0-9,]+ env steps\/seed).*(success [0-9.]+ ± [0-9.]+).*(flipped [0-9.]+).*(falls before g\* [0-9.]+ at t\/T [0-9.]+).*(approx_kl [0-9.e+-]+).*(entropy [0-9.e+-]+).*/\1 | \2 | \3 | \4 | \5 | \6/' \
      | cut -c1-240
    ;;
  ppo_ants)
    # Issue 14: rerl_ppo on the ants with restarts after a terminal (ppo.restart_on_terminal,
    # session 23: brax's auto-reset) against session 22's rule (no_restart), as committed and at
    # brax's recipe; sr as committed beside them (one update per episode, never restarts).
    # 8 processes, $MINUTES (default 4.5) each.
    m=${MINUTES:-4.5}
    learn \
      "free_ant rerl_ppo ref,no_restart,ppo_brax,ppo_brax_no_restart $m" \
      "ant_maze rerl_ppo ref,ppo_brax $m" "free_ant sr ref $m" "ant_maze sr ref $m"
    ;;
  ppo_sparse)
    # Session 27: goalgan (PPO, HER's sparse reward, GOID goals) learned the free ant to
    # 0.47-0.52 in 3.5-5 min where rerl_ppo (Eq. 2's shaped reward) reached 0.15 in the same
    # call. rerl_ppo under the sparse reward (variant sparse) against as committed, goalgan
    # and sr beside them; on ant_maze and point_nd N = 2..6 rerl_ppo is issue 16's missing
    # reference for goalgan (point_nd: each N 0.5 min, evaluated every 8 s). 8 processes,
    # $MINUTES (default 4) each.
    m=${MINUTES:-4}
    learn \
      "free_ant rerl_ppo ref,sparse $m" "free_ant goalgan ref $m" "free_ant sr ref $m" \
      "ant_maze rerl_ppo ref,sparse $m" "ant_maze goalgan ref $m" \
      "point_nd rerl_ppo ref+n3+n4+n5+n6 0.5 8"
    ;;
  point_nd_fine)
    # Issue 13's point_nd target on a finer grid: session 27 had rerl ahead of her at N = 2, 3
    # at 0.2 M steps and every method at 1.0 at its first eval (0.6-1.2 M) for N = 4..6. Here a
    # chunk is one iteration (0.1 M steps) and every chunk is evaluated; her, rerl, hgg, goalgan,
    # N = 2..6 in turn, 0.4 min each. 4 processes.
    MAX_LIMIT_S=560 learn \
      "point_nd her n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd rerl n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd hgg n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd goalgan n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0"
    ;;
  ablation13)
    # Issue 13's ablation table on the GPU: point_maze's committed rerl against the same with
    # one of its departures from the paper set back at a time (Eq. 2's reward, g kept once
    # reached, no envs on their own task, 1-step targets, γ 0.98, λ 0.1: the defaults before
    # sessions 12-18), her beside them. 8 processes, $MINUTES (default 4) each.
    m=${MINUTES:-4}
    learn \
      "point_maze rerl ref,eq2,stay,paper,nstep1,gamma098,lam01 $m" "point_maze her ref $m"
    ;;
  ants_restart)
    # Issue 12 (session 29): restarts after a fall, free_ant's off-policy default since session
    # 29 (her 0.443 against 0.237, rerl 0.530 against 0.163 on a shared H200; her alone 0.76 at
    # 7 min), on ant_maze, where nothing has learned, against its committed rule (her, rerl);
    # on free_ant the eval failures are still falls (success + falls ≈ 0.98), so her's
    # committed config beside a fall penalty of 0.1 (p = 1 froze the ant), ε 0.1, and γ 0.99
    # and 0.995, which make a fall cost more than failing upright far from g (at 0.98 the two
    # are alike). 8 processes, $MINUTES (default 7) each.
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn \
      "free_ant her ref,restart_penalty01,restart_rand01,gamma099,gamma995 $m" \
      "ant_maze her ref,restart $m" "ant_maze rerl restart $m"
    ;;
  ppo_ref)
    # Issue 14's reference for what PPO alone reaches: brax's own PPO trainer on the task g*,
    # under rerl_ppo's reward and PPO settings on each ant (brax_ppo_reference.py, 3 seeds as 3
    # processes), rerl_ppo as committed beside it. 8 processes, $MINUTES (default 7) each.
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn \
      "free_ant rerl_ppo ref $m" "free_ant brax_ppo ref $m" \
      "ant_maze rerl_ppo ref $m" "ant_maze brax_ppo ref $m"
    ;;
  ants_long)
    # Issue 12 (session 28): free_ant her alone reached 0.58-0.64 in 7 min, and every eval
    # episode it failed was one the ant fell in (success + falls ≈ 1 from 3 min on). Under HER's
    # sparse reward a fall costs nothing against failing upright (V_fail at the floor), so: a
    # penalty past the floor (penalty1), and restarts after a fall (every life replayed),
    # against the committed config; rerl beside them (issue 13's ant target: rerl ahead of her
    # in time to 0.8). 4 processes, $MINUTES (default 7) each. Ran in session 29, after which
    # free_ant's ref restarts, so this mode now runs the old rule as pre_s29.
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn "free_ant her pre_s29,penalty1,ref $m" "free_ant rerl pre_s29 $m"
    ;;
  ppo_long)
    # Issues 14 and 16. Session 31 (8 processes, 5 min, H100): on the free ant rerl_ppo with
    # every env on g* reached 0.377 against 0.103 with generated goals, so free_ant.json now
    # sets target_share 1 for PPO (ref; `paper` is the old 0); goalgan led at 0.697, and on
    # ant_maze 0.116 against rerl_ppo's 0.018. Here: longer runs of both on both ants, and
    # ant_maze's rerl_ppo with every env on g* (share100) too. 6 processes, $MINUTES (default 7).
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn \
      "free_ant rerl_ppo ref,paper $m" "free_ant goalgan ref $m" \
      "ant_maze rerl_ppo ref,share100 $m" "ant_maze goalgan ref $m"
    ;;
  point_nd6)
    # Issue 13's N = 6 on the fine grid (session 28's point_nd_fine ran out of its limit before
    # N = 6), 0.6 min each; rerl_ppo N = 2..6 on the same grid (issue 16's reference for
    # goalgan); and the ablation's last cell on point_maze: every paper reading back at once
    # (literal) beside the committed rerl and her, 3.5 min. 8 processes.
    MAX_LIMIT_S=560 learn \
      "point_nd her n6_c1 0.6 0" "point_nd rerl n6_c1 0.6 0" "point_nd hgg n6_c1 0.6 0" \
      "point_nd goalgan n6_c1 0.6 0" "point_nd rerl_ppo n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_maze rerl ref,literal 3.5" "point_maze her ref 3.5"
    ;;
  issue13)
    # ablation13 and point_nd_fine in one call, as session 28 ran them (12 processes; each
    # process of point_nd_fine compiles five programs one after another, so its N = 6 may not
    # fit the limit: point_nd6 runs it alone). $MINUTES (default 3.5) for point_maze.
    m=${MINUTES:-3.5}
    MAX_JOBS=12 MAX_LIMIT_S=540 learn \
      "point_maze rerl ref,eq2,stay,paper,nstep1,gamma098,lam01 $m" "point_maze her ref $m" \
      "point_nd her n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd rerl n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd hgg n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0" \
      "point_nd goalgan n2_c1+n3_c1+n4_c1+n5_c1+n6_c1 0.4 0"
    ;;
  goalgan_alone)
    # The best ant learner of session 27 alone on the GPU for $MINUTES (default 7): free_ant
    # goalgan, 3 seeds (issue 16's curve, and what PPO reaches on the free ant in minutes).
    m=${MINUTES:-7}
    MAX_LIMIT_S=580 learn "free_ant goalgan ref $m"
    grep eval "$out/learning.txt" | cut -c1-320
    ;;
  baselines_ants)
    # Issues 15 and 16's curves on the ants: hgg and goalgan beside her and rerl as the same
    # call's reference (session 27), the committed configs. 8 processes, $MINUTES (default 3.5).
    m=${MINUTES:-3.5}
    learn \
      "free_ant her ref $m" "free_ant rerl ref $m" "free_ant hgg ref $m" \
      "free_ant goalgan ref $m" "ant_maze her ref $m" "ant_maze rerl ref $m" \
      "ant_maze hgg ref $m" "ant_maze goalgan ref $m"
    ;;
  baselines_points)
    # Issues 15 and 16's curves on the point envs (session 27): point_maze her, rerl, hgg,
    # goalgan, rerl_ppo for $MINUTES (default 3) each; point_nd N = 2..6, each N for 0.5 min
    # (evaluated every 8 s: point_nd is learned in 0.1-0.3 M steps), the five N one after the
    # other in one process per method. 9 processes share the GPU.
    m=${MINUTES:-3}
    MAX_JOBS=9 learn \
      "point_maze her ref $m" "point_maze rerl ref $m" "point_maze hgg ref $m" \
      "point_maze goalgan ref $m" "point_maze rerl_ppo ref $m" \
      "point_nd her ref+n3+n4+n5+n6 0.5 8" "point_nd rerl ref+n3+n4+n5+n6 0.5 8" \
      "point_nd hgg ref+n3+n4+n5+n6 0.5 8" "point_nd goalgan ref+n3+n4+n5+n6 0.5 8"
    ;;
  point)
    # Issues 13, 15, 16 on point_maze: her against rerl as committed (half the envs on their own
    # task, hp.rerl.target_share 0.5; γ = 1 − 1/T = 0.995; λ 0.01; 10-step targets; HER's
    # reward; g* once g is reached), the configs before session 18 (her nstep5, rerl pre_s18),
    # rerl under Eq. 2 (eq2) and at share 0 (paper), hgg and goalgan; 8 processes, $MINUTES
    # (default 4) minutes each, 3 seeds.
    m=${MINUTES:-4}
    bash experiments/bench/gpu_learning.sh \
      "point_maze her ref,nstep5 $m" "point_maze rerl ref,pre_s18,eq2,paper $m" \
      "point_maze hgg ref $m" "point_maze goalgan ref $m" > "$out/learning.txt" 2>&1
    tail -60 "$out/learning.txt"
    ;;
  *)
    echo "usage: gpu_plan.sh bench|short|learning|ant|alone|ants_restart|ppo_ref|ants_long|ppo_long|point_nd6|issue13|rerl_ants|ppo_ants|ppo_falls|pair|maze_long|mixed|ppo_sparse|goalgan_alone|point_nd_fine|ablation13|baselines_ants|baselines_points|point" >&2; exit 2 ;;
esac
