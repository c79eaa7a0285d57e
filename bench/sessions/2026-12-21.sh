#!/usr/bin/env bash
# GPU session script after the H100 calls of 2026-12-21 (docs/BENCHMARKS.md, "On an H100 (2026-12-21)"): the
# adaptive normaliser, not the bytes, holds sparse training back (soccer-20: dense's FLOP, 1.37x its bytes, 2.5x
# its time), so this call first asks where the update's device time goes, kernel by kernel, and times the
# normaliser as one fused kernel per pass (`normaliser_kernel="fused"`, setting `fast-fused`) against the three
# kernels of `fast-pallas`, in one process. One call, most wanted first, each step cut to the time left of
# TOTAL_S (a call may run 600 s). Each step's log and JSON land in a work folder packed into ONE tar in $OUT
# after every step (a call returns at most 8 files).
#   PART=1: #15: the kernel profile of coverage-30 sparse, `fast-fused` beside `fast-pallas`, the normaliser
#           alone (bench/normaliser_mlp.py --mlps scores), soccer-20 the same,
#           the profile of dense, the fused entity kernels at 64 and 32 pairs a block (128 did not fit shared
#           memory), formation-20 rows, 1024 envs, 8 minibatches.
#   PART=mini: for a call of under 3 minutes: `fast-fused` beside `fast-pallas` on coverage-30.
#   PART=2: #19: the env main suite with the Pallas assignment as the default on one GPU (EnvConfig.assignment_impl
#           "auto"), soccer-20's and formation-20's profiles, the n = 300 profile with the kernel.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
KP="python3 bench/kernel_profile.py --num-envs 4096 --trace-dir /tmp/kernel-trace"  # outside $W: not packed
if [ "$PART" = mini ]; then
  step cov_fused 170 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-fused $Q \
    --out "$W/cov_fused.json"
elif [ "$PART" = 1 ]; then
  # Where one update's device time goes (the trace's "XLA Ops" line, grouped by JAX operation).
  step kprof_sparse 150 $KP --scene coverage --attention sparse --setting fast-pallas --out "$W/kprof_sparse.json"
  rm -rf /tmp/kernel-trace  # large; the JSON holds the table
  step cov_fused 180 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-fused $Q \
    --out "$W/cov_fused.json"
  # The whole normaliser alone: XLA, the three kernels and the fused one over tile heights and warps.
  step scores_kernel 90 python3 bench/normaliser_mlp.py --samples 1024 --mlps scores --fused-rows 4 8 16 \
    --warps 2 4 8 --out "$W/scores_kernel.json"
  step kprof_fused 100 $KP --scene coverage --attention sparse --setting fast-fused --out "$W/kprof_fused.json"
  rm -rf /tmp/kernel-trace
  step soccer_fused 100 $TT --scenes soccer --attentions sparse --settings fast-fused $Q --out "$W/soccer_fused.json"
  step kprof_dense 80 $KP --scene coverage --attention dense --setting fast-pallas --out "$W/kprof_dense.json"
  rm -rf /tmp/kernel-trace
  # The fused entity kernels asked 409 KB of shared memory at 128 pairs a block: do 64 or 32 fit?
  step entity_kernel 90 python3 bench/entity_kernel.py --samples 4096 --ops attention --pairs 64 32 \
    --warps 4 --stages 1 --precisions tf32 --repeat 3 --out "$W/entity_kernel.json"
  step formation 100 $TT --scenes formation --attentions sparse dense --settings fast-pallas $Q \
    --out "$W/formation.json"
  step b1024 100 $TT --scenes coverage soccer --attentions sparse --settings fast-pallas --num-envs 1024 --no-peer \
    --no-phases --no-analysis --out "$W/b1024.json"
  step mb8 80 python3 bench/train_throughput.py --num-minibatches 8 --scenes coverage --attentions sparse \
    --settings fast-pallas $Q --out "$W/mb8.json"
else
  # #19: the main suite with the assignment kernel as the default on one GPU, beside JaxMARL in one process.
  step env_main 200 python3 bench/env_throughput.py --suites main --out "$W/env_main.json"
  step profile_soccer 120 python3 bench/env_throughput.py --suites profile --profile-scene soccer --steps 20 \
    --out "$W/env_profile_soccer.json"
  step profile_formation 120 python3 bench/env_throughput.py --suites profile --profile-scene formation \
    --steps 20 --out "$W/env_profile_formation.json"
  step profile_n300 150 python3 bench/env_throughput.py --suites profile --profile-n 300 --profile-batch 1024 \
    --steps 20 --out "$W/env_profile_n300.json"
fi
