#!/usr/bin/env bash
# GPU session script after the H200 calls of 2026-12-21, ninth session (docs/BENCHMARKS.md, "On an H200
# (2026-12-21, ninth session)"): "pallas-acc" (psi's weight gradients summed per env) ran at 1.04x "pallas" and
# is now the default on one GPU, with 16-high accumulators that were timed in psi alone, not yet in an update.
# What is left after the normaliser is the entity path: 27% of a sparse update and 64% of a dense one, its
# kernels at the card's memory rate. The fused entity kernels (encodings recomputed, never stored) have not
# compiled at 128 pairs a block and have never been timed: they go first. One call, most wanted first, each step
# cut to the time left of TOTAL_S (a call may run 600 s). Each step's log and JSON land in a work folder packed
# into ONE tar in $OUT after every step.
#   PART=1: #15: the entity kernels alone at 64 and 32 pairs; psi alone with [K, block] tiles; coverage-30
#           sparse: fast-pallas beside fast-pallas-acc (the default as committed), fast-pallas-acc-hidden,
#           fast-pallas-acc-entity and fast-pallas-acc-bf16;
#           dense: fast beside fast-entity; soccer-20 sparse fast-pallas beside fast-pallas-acc; phi alone.
#   PART=combo: the entity kernels alone; coverage-30 sparse fast-pallas-acc beside fast-pallas-acc-hidden and
#           fast-pallas-acc-entity; then the campaign (the ladder) with the time left, its bundles into $OUT.
#   PART=mini: for a call of under 3 minutes: the entity kernels alone, then fast-pallas-acc beside
#           fast-pallas-acc-entity on coverage-30 sparse.
#   PART=2: #19: coverage-100 and 300 with the assignment as the Pallas search kernel beside JaxMARL; the
#           n = 300 profile's rows not yet reached (the kernel, no contacts, the neighbour list, the nearest-agent
#           reward, the assignment alone); soccer-20's profile at B = 16384.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
EK="python3 bench/entity_kernel.py --samples 4096 --ops attention --pairs 64 32 --warps 4 --stages 1 \
  --precisions tf32 --repeat 3"
if [ "$PART" = mini ]; then
  step entity_kernel 60 $EK --out "$W/entity_kernel.json"
  step cov_entity 150 $TT --scenes coverage --attentions sparse --settings fast-pallas-acc fast-pallas-acc-entity \
    $Q --out "$W/cov_entity.json"
elif [ "$PART" = combo ]; then
  # When the budget holds one call only: the entity kernels alone, the new default beside [K, block] tiles and
  # the fused entity kernels, then the campaign (coverage-3's sources again, then their curricula) with the rest.
  step entity_kernel 60 $EK --out "$W/entity_kernel.json"
  step cov_hidden 200 $TT --scenes coverage --attentions sparse --settings fast-pallas-acc fast-pallas-acc-hidden \
    fast-pallas-acc-entity $Q --out "$W/cov_hidden.json"
  B=$(($(left 600) - 30))
  step campaign $((B + 25)) python3 train/campaign.py --budget "$B" --manifest train/campaign-ladder.json \
    --bundle-out "$OUT"
elif [ "$PART" = 1 ]; then
  step entity_kernel 70 $EK --out "$W/entity_kernel.json"
  # psi alone with [K, block] tiles (layout="hidden"), the forward's sum over the hidden units within a thread.
  step psi_layout 60 python3 bench/normaliser_mlp.py --samples 4096 --mlps psi --blocks 128 --warps 4 8 \
    --acc-blocks 16 --dot-blocks --layouts elements hidden --out "$W/psi_layout.json"
  step cov_settings 270 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-pallas-acc \
    fast-pallas-acc-hidden fast-pallas-acc-entity fast-pallas-acc-bf16 $Q --out "$W/cov_settings.json"
  step dense_entity 110 $TT --scenes coverage --attentions dense --settings fast fast-entity $Q \
    --out "$W/dense_entity.json"
  step soccer_acc 150 $TT --scenes soccer --attentions sparse --settings fast-pallas fast-pallas-acc $Q \
    --out "$W/soccer_acc.json"
  step phi_kernel 60 python3 bench/normaliser_mlp.py --samples 4096 --mlps phi --blocks 128 --warps 4 \
    --acc-blocks 16 32 --dot-blocks 32 --out "$W/phi_kernel.json"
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
