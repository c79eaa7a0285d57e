#!/usr/bin/env bash
# GPU session script after the H200 calls of 2026-12-20 (docs/BENCHMARKS.md, "On an H200 (2026-12-20)"): the
# XLA form of the adaptive normaliser spends minutes in XLA's autotuning and `main` no longer compiles within a
# row's time, so every sparse row here uses the Pallas normaliser (`fast-pallas`, the default on one GPU now).
# One call, most wanted first, each step cut to the time left of TOTAL_S (a call may run 600 s). Each step's
# log and JSON land in a work folder that is packed into ONE tar in $OUT after every step: a call returns at
# most 8 files, and on 2026-12-20 the JSON files of a 12-file $OUT did not come back.
#   PART=1: #15's rows at 4096 envs, throughput only: coverage-30 sparse fast-pallas beside fast-pallas-entity
#           (the fused entity kernels) and those kernels alone (bench/entity_kernel.py), the same in bfloat16,
#           soccer-20 sparse, coverage-30 dense (beside fast-entity) and sparsemax, the MLP peer; the normaliser's MLPs alone
#           (bench/normaliser_mlp.py: XLA against the Pallas kernel's block sizes and warps); after the bf16
#           row and after dense, bench/hlo_bytes.py: which instructions move the bytes per env step.
#   PART=mini: for a call of under 3 minutes, bench/entity_kernel.py's composite op, then fast-pallas-entity.
#   PART=2: the env main suite with the new per-backend unroll defaults (#19), the profile (cost analysis, phase split) of soccer and dense; #19's Pallas assignment kernel and
#           the env profile at n = 300, then soccer-20's and formation-20's; formation-20; 1024 envs; 8 minibatches; `main` with its own long limit.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
. "$(dirname "$0")/steps.sh"
if [ "$PART" = mini ]; then  # a call of under 3 minutes: the entity kernels alone beside XLA, then one row
  step entity_kernel 70 python3 bench/entity_kernel.py --samples 4096 --ops attention --pairs 128 \
    --warps 4 8 --stages 1 --precisions tf32 --repeat 5 --out "$W/entity_kernel.json"
  step cov_entity 150 $TT --scenes coverage --attentions sparse --settings fast-pallas-entity $Q \
    --out "$W/cov_entity.json"
elif [ "$PART" = 1 ]; then
  # fast-pallas, then the entity encoder inside the fused entity kernels (new, never compiled by Triton), in one
  # process: their ratio is a same-run comparison.
  step cov_pallas 210 $TT --scenes coverage --attentions sparse --settings fast-pallas fast-pallas-entity $Q \
    --out "$W/cov_pallas.json"
  step entity_kernel 70 python3 bench/entity_kernel.py --samples 4096 --ops attention logits --pairs 128 64 \
    --warps 4 8 --stages 1 --precisions tf32 --repeat 5 --out "$W/entity_kernel.json"
  step cov_pallas_bf16 120 $TT --scenes coverage --attentions sparse --settings fast-pallas-bf16 $Q \
    --out "$W/cov_pallas_bf16.json"
  # Where the 77 MB per env step go: the forward's and the loss gradient's instructions ranked by bytes.
  step hlo_sparse 100 python3 bench/hlo_bytes.py --scene coverage --attention sparse --setting fast-pallas \
    --out "$W/hlo_sparse.json"
  step soccer 120 $TT --scenes soccer --attentions sparse --settings fast-pallas $Q --out "$W/soccer.json"
  step cov_dense 180 $TT --scenes coverage --attentions dense --settings fast fast-entity $Q --out "$W/cov_dense.json"
  step hlo_dense 80 python3 bench/hlo_bytes.py --scene coverage --attention dense --setting fast \
    --out "$W/hlo_dense.json"
  step cov_sparsemax 100 $TT --scenes coverage --attentions sparsemax --settings fast $Q --out "$W/cov_sparsemax.json"
  step peer 80 $TT --scenes coverage --attentions mlp --settings fast $Q --out "$W/peer.json"
  # The normaliser's MLPs alone: XLA forms against the Pallas kernel's block sizes and warp counts.
  step mlp_kernel 90 python3 bench/normaliser_mlp.py --samples 4096 --blocks 128 256 512 --warps 4 8 \
    --out "$W/normaliser_mlp.json"
else
  # #19's deliverable 1: the env defaults now unroll on a GPU (EnvConfig.unrolls: every substep, 8 assignment
  # steps), beside JaxMARL in the same process.
  step env_main 150 python3 bench/env_throughput.py --suites main --out "$W/env_main.json"
  step analysis 240 $TT --scenes soccer coverage --attentions sparse dense --settings fast-pallas --num-envs 4096 \
    --no-peer --out "$W/analysis.json"
  step pallas_assign 150 python3 bench/env_throughput.py --suites levers --steps 50 --out "$W/env_pallas.json" \
    --only "assignment alone, unroll 1" "assignment alone, pallas" "assignment alone, pallas, row_gather='load'" \
    "assignment alone, pallas, warm start" "assignment alone, unroll 1, warm start" \
    "velocity + substep_unroll=10 + assignment_unroll=8 + warm" "assignment_impl='pallas'"
  # #19's scaling: which part of the step grows with n on the GPU (the CPU's answer: contacts, BENCHMARKS).
  step profile_n300 180 python3 bench/env_throughput.py --suites profile --profile-n 300 --profile-batch 1024 \
    --steps 20 --out "$W/env_profile_n300.json"
  # #19's item 3: what soccer-20's and formation-20's steps spend (one stage changed at a time).
  step profile_soccer 120 python3 bench/env_throughput.py --suites profile --profile-scene soccer --steps 20 \
    --out "$W/env_profile_soccer.json"
  step profile_formation 120 python3 bench/env_throughput.py --suites profile --profile-scene formation \
    --steps 20 --out "$W/env_profile_formation.json"
  step formation 100 $TT --scenes formation --attentions sparse --settings fast-pallas $Q --out "$W/formation.json"
  step b1024 100 $TT --scenes coverage soccer --attentions sparse --settings fast-pallas --num-envs 1024 --no-peer \
    --no-phases --no-analysis --out "$W/b1024.json"
  step mb8 80 python3 bench/train_throughput.py --num-minibatches 8 --scenes coverage --attentions sparse \
    --settings fast-pallas $Q --out "$W/mb8.json"
  step cov_main 300 $TT --scenes coverage --attentions sparse --settings main $Q --out "$W/cov_main.json"
fi
