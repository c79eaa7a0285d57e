#!/usr/bin/env bash
# GPU session script after the one H100 call of 2026-12-22 (docs/BENCHMARKS.md, "On an H100 (2026-12-22, tenth
# session)"): "pallas-acc-hidden" (the MLP kernels' tiles [K, block]) ran at 1.19x "pallas-acc" and is now the
# default on one GPU. The fused entity kernels gave no row again: bench/entity_kernel.py printed nothing in 60 s
# and fast-pallas-acc-entity was still compiling at 180 s, so they get steps of their own, last, with the
# kernel bench now printing each compile as it goes. One call, most wanted first, each step cut to the time left
# of TOTAL_S (a call may run 600 s). Each step's log and JSON land in a work folder packed into ONE tar in $OUT
# after every step.
#   PART=1: #15: coverage-30 sparse, the new default beside it with bfloat16; soccer-20 sparse acc beside
#           acc-hidden; psi alone in both layouts; dense fast; the entity kernels alone (32 pairs, then 64).
#   PART=rest: PART=1 without its first step (after a PART=combo call on the same session's card).
#   PART=combo: for a budget that holds one call: coverage-30 sparse hidden beside hidden-bf16, then the
#           campaign (the ladder) with the time left, its bundles into $OUT.
#   PART=2: #19, bench/sessions/2026-12-23.sh's PART=2 (never run): coverage-100 and 300 with the Pallas
#           search kernel beside JaxMARL; the n = 300 profile's rows; soccer-20's profile at B = 16384.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
if [ "$PART" = 1 ] || [ "$PART" = rest ]; then
  [ "$PART" = rest ] || step cov_hidden 170 $TT --scenes coverage --attentions sparse --settings fast-pallas-acc-hidden \
    fast-pallas-acc-hidden-bf16 $Q --out "$W/cov_hidden.json"
  step soccer_hidden 150 $TT --scenes soccer --attentions sparse --settings fast-pallas-acc fast-pallas-acc-hidden \
    $Q --out "$W/soccer_hidden.json"
  step psi_layout 60 python3 bench/normaliser_mlp.py --samples 4096 --mlps psi --blocks 128 --warps 4 8 \
    --acc-blocks 16 --dot-blocks --layouts elements hidden --out "$W/psi_layout.json"
  step dense 80 $TT --scenes coverage --attentions dense --settings fast $Q --out "$W/dense.json"
  step entity_kernel 150 python3 bench/entity_kernel.py --samples 4096 --ops logits attention --pairs 32 64 \
    --warps 4 --stages 1 --precisions tf32 --repeat 3 --out "$W/entity_kernel.json"
elif [ "$PART" = combo ]; then
  step cov_hidden 170 $TT --scenes coverage --attentions sparse --settings fast-pallas-acc-hidden \
    fast-pallas-acc-hidden-bf16 $Q --out "$W/cov_hidden.json"
  B=$(($(left 600) - 30))
  step campaign $((B + 25)) python3 train/campaign.py --budget "$B" --manifest train/campaign-ladder.json \
    --bundle-out "$OUT"
else
  # #19 item 4: the assignment past n = 64 as one Pallas kernel (the search with rows loaded per trip; new,
  # CPU-verified only) beside JaxMARL at B = 4096, then the n = 300 profile's rows not yet reached with the
  # default (while-loop) and the kernel in one process. One substep is slower at n = 300: agents fly and the
  # assignment's trips triple (docs/BENCHMARKS.md, ninth session), which puts it at half or more of the step.
  step scaling_kernel 200 python3 bench/env_throughput.py --suites scaling --sizes 300 100 --steps 20 \
    --env-set "assignment_impl='pallas'" --out "$W/env_scaling_kernel.json"
  step profile_n300 200 python3 bench/env_throughput.py --suites profile --profile-n 300 --profile-batch 1024 \
    --steps 20 --only "search kernel" "assignment" "no contacts" "neighbour list" "nearest-agent" \
    --out "$W/env_profile_n300.json"
  step profile_soccer 120 python3 bench/env_throughput.py --suites profile --profile-scene soccer \
    --profile-batch 16384 --steps 20 --out "$W/env_profile_soccer.json"
fi
