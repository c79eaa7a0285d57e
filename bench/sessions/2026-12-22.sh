#!/usr/bin/env bash
# GPU session script after the H200 calls of 2026-12-21 (docs/BENCHMARKS.md, "On an H200 (2026-12-21, eighth
# session)"): the kernel profile put psi's backward at 28% of a sparse update, its four weight-gradient
# reductions along the element axis (cross-thread in Triton) and per-block partials the suspects. This call times
# two backwards that avoid both, one program per env looping over its blocks: elementwise accumulators reduced
# once (`normaliser_kernel="pallas-acc"`, setting `fast-pallas-acc`) and in-kernel float32 dots
# (`"pallas-dot"`, `fast-pallas-dot`), against `fast-pallas`, in one process, then profiles the first (bench/kernel_profile.py now turns
# XLA's command buffers off, without which the trace names no instruction, and rolls every group up by the part
# of the network). One call, most wanted first, each step cut to the time left of TOTAL_S (a call may run 600 s).
# Each step's log and JSON land in a work folder packed into ONE tar in $OUT after every step.
#   PART=1: #15: fast-pallas beside fast-pallas-acc and fast-pallas-dot (coverage-30 sparse); the profile of
#           fast-pallas-acc; psi and phi alone (the three backwards, over blocks); soccer-20 the same three;
#           dense's profile; the fused entity kernels at 64 and 32 pairs a block (128 did not fit shared memory).
#   PART=mini: for a call of under 3 minutes: fast-pallas beside fast-pallas-acc on coverage-30.
#   PART=2: #19: coverage-30's profile with the assignment kernel, the scaling suite at n = 100 and 300 beside
#           JaxMARL (the while-loop assignment past n = 64), the n = 300 profile's remaining rows.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
KP="python3 bench/kernel_profile.py --num-envs 4096 --top 40 --trace-dir /tmp/kernel-trace"  # trace outside $W
if [ "$PART" = mini ]; then
  step cov_acc 170 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-pallas-acc $Q \
    --out "$W/cov_acc.json"
elif [ "$PART" = 1 ]; then
  step cov_acc_dot 210 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-pallas-acc \
    fast-pallas-dot $Q --out "$W/cov_acc_dot.json"
  step kprof_acc 110 $KP --scene coverage --attention sparse --setting fast-pallas-acc --out "$W/kprof_acc.json"
  rm -rf /tmp/kernel-trace  # large; the JSON holds the table
  # psi (2 -> 64 -> 1) and phi alone: the three backwards, over blocks, accumulator heights, warps.
  step psi_kernel 90 python3 bench/normaliser_mlp.py --samples 4096 --mlps psi phi --blocks 128 256 --warps 4 8 \
    --acc-blocks 16 32 --dot-blocks 32 --out "$W/psi_kernel.json"
  step soccer_acc_dot 120 $TT --scenes soccer --attentions sparse --settings fast-pallas fast-pallas-acc \
    fast-pallas-dot $Q --out "$W/soccer_acc_dot.json"
  step kprof_dense 90 $KP --scene coverage --attention dense --setting fast-pallas --out "$W/kprof_dense.json"
  rm -rf /tmp/kernel-trace
  step entity_kernel 90 python3 bench/entity_kernel.py --samples 4096 --ops attention --pairs 64 32 \
    --warps 4 --stages 1 --precisions tf32 --repeat 3 --out "$W/entity_kernel.json"
else
  # #19: what remains of coverage-30's step with the assignment kernel as the default (0.72x JaxMARL at B = 4096).
  step profile_coverage 150 python3 bench/env_throughput.py --suites profile --profile-scene coverage --steps 20 \
    --out "$W/env_profile_coverage.json"
  # #19 item 4: coverage at n = 100 and 300 beside JaxMARL at the same n, B = 4096 (the issue's 0.39x at 300).
  step scaling 200 python3 bench/env_throughput.py --suites scaling --sizes 100 300 --steps 20 \
    --out "$W/env_scaling.json"
  step profile_n300 150 python3 bench/env_throughput.py --suites profile --profile-n 300 --profile-batch 1024 \
    --steps 20 --out "$W/env_profile_n300.json"
fi
