#!/usr/bin/env bash
# GPU session script after the three H100 calls of 2026-12-22 (docs/BENCHMARKS.md, "On an H100 (2026-12-22,
# thirteenth session)"): bfloat16 gave 1.33x on top of the `[K, block]` tiles (coverage-30 sparse 31.5k against
# 23.6k), soccer-20 sparse reached 47.8k, the fused entity kernels compiled and lost to XLA, and the assignment's
# search kernel put coverage-300 at 2.53x JaxMARL, but only its outputs' finiteness was checked on the GPU. One
# call, most wanted first, each step cut to the time left of TOTAL_S (a call may run 600 s). Each step's log and
# JSON land in a work folder packed into ONE tar in $OUT after every step.
#   PART=1: #15 first (training throughput is this turn's first priority): the kernel profile of the default
#           sparse update (pallas-acc-hidden), to say what holds it now; then #19: the compiled assignment
#           kernels against scipy and along coverage rollouts (bench/assign_check.py; if it passes,
#           assignment_solver may pick the search kernel past n = 64); soccer-20 sparse with bfloat16 beside
#           float32; formation-20 sparse and dense.
#   PART=2: #19 with the kernels the default (assignment_check passed, 2026-12-22): the check at n = 512, the
#           scaling suite at n = 300 and 100 and the main suite, JaxMARL beside them.
#   PART=3: #15: formation-20's training rows (cut in PART=1 while compiling); #19 item 3: the env profile (one
#           stage changed at a time: substeps, contacts, the Jacobian, auto-reset) of soccer-20 and formation-20
#           at B = 4096, to say what keeps them at 0.64-0.70x JaxMARL.
#   PART=4: the campaign for CAMPAIGN_S (default 300) seconds (the bf16 chain first), then PART=3's formation rows.
#           (Ran on 2026-12-24, one H200.)
#   PART=5: #15's table where it has no row on the current code: formation-20 and soccer-20 with sparsemax at
#           4096 envs; coverage-30 sparse with the cheaper named variant, a one-layer entity encoder ("-enc1"), in
#           float32 and bfloat16 beside the default in one process; then the three scenes at 1024 envs (sparse with
#           the default on one GPU, dense, sparsemax). (Ran on 2026-12-24, eighteenth session, one H200.)
#   The campaign (#16) is also its own call: docs/GPU.md, "Ready for the next session".
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
KP="python3 bench/kernel_profile.py --num-envs 4096 --top 40 --trace-dir /tmp/kernel-trace"  # trace outside $W
if [ "$PART" = 1 ]; then
  step kprof_hidden 150 $KP --scene coverage --attention sparse --setting fast-pallas-acc-hidden \
    --out "$W/kprof_hidden.json"
  rm -rf /tmp/kernel-trace  # large; the JSON holds the table
  step assign_check 200 python3 bench/assign_check.py --out "$W/assign_check.json"
  step soccer_bf16 130 $TT --scenes soccer --attentions sparse --settings fast-pallas-acc-hidden \
    fast-pallas-acc-hidden-bf16 $Q --out "$W/soccer_bf16.json"
  step formation 120 $TT --scenes formation --attentions sparse dense --settings fast $Q --out "$W/formation.json"
elif [ "$PART" = 4 ]; then  # 2026-12-23: #15's two open items in one call: the bf16 chain, then formation's rows
  # the campaign (#16) first: the ladder trains its bf16 chain (coverage 3 -> 5) first, beside the float32 one
  # that is done, which says whether the paper's grid may train in bfloat16; its bundles land in $OUT
  CB=${CAMPAIGN_S:-300}
  step campaign $((CB + 40)) env BUDGET="$CB" OUT="$OUT" bash "$(dirname "$0")/campaign.sh"
  step formation_sparse 130 $TT --scenes formation --attentions sparse --settings fast-pallas-acc-hidden $Q \
    --out "$W/formation_sparse.json"
  step formation_dense 100 $TT --scenes formation --attentions dense --settings fast $Q --out "$W/formation_dense.json"
elif [ "$PART" = 5 ]; then  # 2026-12-24: the rows #15's table still lacks, one process a step
  step formation_sparsemax 100 $TT --scenes formation --attentions sparsemax --settings fast $Q \
    --out "$W/formation_sparsemax.json"
  step soccer_sparsemax 100 $TT --scenes soccer --attentions sparsemax --settings fast $Q --out "$W/soccer_sparsemax.json"
  # the cheaper named variant (a one-layer entity encoder, "-enc1"; not the paper's network) beside the default
  step coverage_enc1 210 $TT --scenes coverage --attentions sparse --settings fast-pallas-acc-hidden \
    fast-pallas-acc-hidden-enc1 fast-pallas-acc-hidden-bf16-enc1 $Q --out "$W/coverage_enc1.json"
  Q1="--no-peer --no-phases --no-analysis --num-envs 1024"
  step b1024_sparse 200 $TT --scenes coverage formation soccer --attentions sparse --settings fast-pallas-acc-hidden \
    $Q1 --out "$W/b1024_sparse.json"
  step b1024_dense_sparsemax 200 $TT --scenes coverage formation soccer --attentions dense sparsemax --settings fast \
    $Q1 --out "$W/b1024_dense_sparsemax.json"
elif [ "$PART" = 3 ]; then  # #15's formation rows, then #19 item 3: what holds soccer and formation at B = 4096
  # sparse with the kernel the default picks on one GPU (`fast`, the XLA normaliser, was cut twice compiling)
  step formation_sparse 130 $TT --scenes formation --attentions sparse --settings fast-pallas-acc-hidden $Q \
    --out "$W/formation_sparse.json"
  step formation_dense 100 $TT --scenes formation --attentions dense --settings fast $Q --out "$W/formation_dense.json"
  EP="python3 bench/env_throughput.py --suites profile --profile-batch 4096 --steps 50"
  step profile_soccer 150 $EP --profile-scene soccer --out "$W/env_profile_soccer.json"
  step profile_formation 150 $EP --profile-scene formation --out "$W/env_profile_formation.json"
else  # the compiled check passed on 2026-12-22 (fourteenth session): "auto" now picks the kernels up to n = 512
  # the compiled check at the kernels' largest n (2026-12-22 checked n <= 300; "auto" picks them to 512)
  step assign_check_512 90 python3 bench/assign_check.py --sizes 512 --rollout-sizes --out "$W/assign_check_512.json"
  step scaling 200 python3 bench/env_throughput.py --suites scaling --sizes 300 100 --steps 20 \
    --out "$W/env_scaling.json"
  step main 240 python3 bench/env_throughput.py --suites main --out "$W/env_main.json"
fi
