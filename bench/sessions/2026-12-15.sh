#!/usr/bin/env bash
# GPU session script for PPO training throughput (#15) and the env's assignment kernel (#19): one call, most
# wanted first, each step cut to the time left of TOTAL_S (a call may run 600 s). Results land in $OUT as
# they come; each throughput row is saved (marked partial) as soon as it is timed.
#   PART=1: coverage-30 sparse at 4096 envs, throughput only (--no-analysis): "main" (the code measured on
#           2026-12-15), then "fast" (every exact lever), "fast-pallas" (and the normaliser's MLPs as Pallas
#           kernels), then each lever alone, to find which one makes the GPU compile slow (2026-12-19, H200: no
#           row of "fast" came back within 190 s, and XLA printed "Very slow compile" for two
#           input_reduce_fusion modules); then bf16, soccer, dense, the MLP peer.
#   PART=2: the cost analysis and phase split of main and fast; the Pallas assignment kernel (#19);
#           formation; 1024 envs; minibatch count; sparsemax; XLA command buffers.
# JAX's compilation cache lives in the working tree (.jax-cache, git-ignored): a later call on the same warm
# machine loads what an earlier one compiled.
set -u
OUT=${OUT:-bench/results/session}
TOTAL_S=${TOTAL_S:-560}
PART=${PART:-1}  # MAIN_S, FAST_S: PART=1's limits for main and fast (a short call splits its time between them)
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/.jax-cache}
T0=$SECONDS
left() { local l=$((TOTAL_S - (SECONDS - T0))); echo $((l < $1 ? l : $1)); }
step() {  # step NAME LIMIT_S command...: run with the smaller of LIMIT_S and the time left
  local name=$1 lim; lim=$(left "$2"); shift 2
  [ "$lim" -gt 30 ] || { echo "skipped $name (no time left)"; return; }
  echo "== $name (limit ${lim}s)"
  timeout -s TERM "$lim" "$@" 2>&1 | grep -v -i warp | tee "$OUT/$name.log"
  echo "${PIPESTATUS[0]}" >"$OUT/$name.rc"  # 124: cut at its limit
}
TT="python3 bench/train_throughput.py --num-steps 32 --num-minibatches 32"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
Q="--no-peer --no-phases --no-analysis --num-envs 4096"
if [ "$PART" = 1 ]; then
  step cov_main "${MAIN_S:-200}" $TT --scenes coverage --attentions sparse --settings main $Q \
    --out "$OUT/tt_cov_main.json"
  if grep -q -i "RESOURCE_EXHAUSTED\|out of memory" "$OUT/cov_main.log"; then
    # main's update does not fit this card at 4096 envs (XLA-CPU asked 85.7 GB for it, an H100 has 78 GiB):
    # main and fast at 2048 envs, for the ratio at one size, before fast at 4096.
    step cov_main_2048 150 $TT --scenes coverage --attentions sparse --settings main fast --no-peer --no-phases \
      --no-analysis --num-envs 2048 --out "$OUT/tt_cov_2048.json"
  elif [ "$(cat "$OUT/cov_main.rc" 2>/dev/null)" = 124 ]; then
    # The update did not compile within the limit: try once more with XLA's GPU autotuning off (a suspect for
    # the "Very slow compile" of 2026-12-19), and keep it off for the rest of the call (written to xla_flags.txt).
    export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0"
    echo "XLA_FLAGS=$XLA_FLAGS from here on" | tee "$OUT/xla_flags.txt"
    step cov_main_noautotune 150 $TT --scenes coverage --attentions sparse --settings main $Q \
      --out "$OUT/tt_cov_main_noautotune.json"
  fi
  step cov_fast "${FAST_S:-240}" $TT --scenes coverage --attentions sparse --settings fast $Q \
    --out "$OUT/tt_cov_fast.json"
  # The adaptive normaliser's MLPs as fused Pallas (Triton) kernels on top of fast (new 2026-12-20).
  step cov_fast_pallas 150 $TT --scenes coverage --attentions sparse --settings fast-pallas $Q \
    --out "$OUT/tt_cov_fast_pallas.json"
  for lever in +pairwise +remat +fold +one-forward fast-noremat; do
    step "cov_${lever#+}" 150 $TT --scenes coverage --attentions sparse --settings "$lever" $Q \
      --out "$OUT/tt_cov_${lever#+}.json"
  done
  step cov_bf16 150 $TT --scenes coverage --attentions sparse --settings fast-bf16 $Q --out "$OUT/tt_cov_bf16.json"
  step soccer 150 $TT --scenes soccer --attentions sparse --settings main fast $Q --out "$OUT/tt_soccer.json"
  step cov_dense 150 $TT --scenes coverage --attentions dense --settings main fast $Q --out "$OUT/tt_cov_dense.json"
  step peer 90 $TT --scenes coverage --attentions mlp --settings fast $Q --out "$OUT/tt_peer.json"
else
  step analysis 300 $TT --scenes coverage --attentions sparse --settings main fast --num-envs 4096 --no-peer \
    --out "$OUT/tt_analysis.json"
  step pallas 150 python3 bench/env_throughput.py --suites levers --steps 50 --out "$OUT/env_pallas.json" --only \
    "assignment alone, unroll 1" "assignment alone, pallas" "assignment alone, pallas, row_gather='load'" \
    "assignment alone, pallas, warm start" "assignment alone, unroll 1, warm start" \
    "velocity + substep_unroll=10 + assignment_unroll=8 + warm" "assignment_impl='pallas'"
  step formation 120 $TT --scenes formation --attentions sparse dense --settings fast fast-bf16 --num-envs 4096 \
    --no-peer --no-phases --no-analysis --out "$OUT/tt_formation.json"
  step b1024 120 $TT --scenes coverage soccer --attentions sparse sparsemax --settings fast --num-envs 1024 \
    --no-phases --no-analysis --out "$OUT/tt_1024.json"
  step mb8 80 python3 bench/train_throughput.py --num-minibatches 8 --scenes coverage --attentions sparse \
    --settings fast --num-envs 4096 --no-peer --no-phases --no-analysis --out "$OUT/tt_mb8.json"
  XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" \
    step cmdbuf 80 $TT --scenes coverage --attentions sparse --settings fast --num-envs 4096 --no-peer \
    --no-phases --no-analysis --out "$OUT/tt_cmdbuf.json"
fi
