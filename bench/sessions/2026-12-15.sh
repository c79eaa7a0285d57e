#!/usr/bin/env bash
# GPU session of 2026-12-15: PPO training throughput (#15), one call, most wanted first, each step cut to
# the time left of TOTAL_S (a call may run 600 s). Results land in $OUT as they come.
#   PART=1: coverage-30 sparse at 4096 envs with every exact lever ("fast") and bfloat16, beside the code
#           before the speed work ("main") and without the rematerialised normaliser ("fast-noremat"),
#           then soccer, dense and the MLP peer with the fast settings.
#   PART=2: the Pallas assignment kernel (#19); each training lever alone; formation; 1024 envs; minibatch
#           count; sparsemax; XLA command buffers.
set -u
OUT=${OUT:-bench/results/session}
TOTAL_S=${TOTAL_S:-560}
PART=${PART:-1}
mkdir -p "$OUT"
T0=$SECONDS
left() { local l=$((TOTAL_S - (SECONDS - T0))); echo $((l < $1 ? l : $1)); }
step() {  # step NAME LIMIT_S command...: run with the smaller of LIMIT_S and the time left
  local name=$1 lim; lim=$(left "$2"); shift 2
  [ "$lim" -gt 30 ] || { echo "skipped $name (no time left)"; return; }
  echo "== $name (limit ${lim}s)"
  timeout -s TERM "$lim" "$@" 2>&1 | grep -v -i warp | tee "$OUT/$name.log"
}
TT="python3 bench/train_throughput.py --num-steps 32 --num-minibatches 32"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
if [ "$PART" = 1 ]; then
  step cov_fast 120 $TT --scenes coverage --attentions sparse --settings fast --num-envs 4096 \
    --no-peer --out "$OUT/tt_cov_fast.json"
  step cov_main 120 $TT --scenes coverage --attentions sparse --settings main --num-envs 4096 --no-peer \
    --no-phases --out "$OUT/tt_cov_main.json"
  # fast without remat: whether the hand-written normaliser backward (relu_mlp, 2026-12-19) helps on a GPU too
  step cov_noremat 100 $TT --scenes coverage --attentions sparse --settings fast-noremat --num-envs 4096 \
    --no-peer --no-phases --out "$OUT/tt_cov_noremat.json"
  step cov_bf16 100 $TT --scenes coverage --attentions sparse --settings fast-bf16 --num-envs 4096 \
    --no-peer --no-phases --out "$OUT/tt_cov_bf16.json"
  step soccer 100 $TT --scenes soccer --attentions sparse --settings fast --num-envs 4096 \
    --no-peer --no-phases --out "$OUT/tt_soccer.json"
  step cov_dense 90 $TT --scenes coverage --attentions dense --settings fast --num-envs 4096 \
    --no-peer --no-phases --out "$OUT/tt_cov_dense.json"
  step peer 60 $TT --scenes coverage --attentions mlp --settings fast --num-envs 4096 --no-peer --no-phases \
    --out "$OUT/tt_peer.json"
else
  step pallas 150 python3 bench/env_throughput.py --suites levers --steps 50 --out "$OUT/env_pallas.json" --only \
    "assignment alone, unroll 1" "assignment alone, pallas" "assignment alone, pallas, row_gather='load'" \
    "assignment alone, pallas, warm start" "assignment alone, unroll 1, warm start" \
    "velocity + substep_unroll=10 + assignment_unroll=8 + warm" "assignment_impl='pallas'"
  step levers 300 $TT --scenes coverage --attentions sparse --settings +fold +pairwise +remat +one-forward \
    fast-noremat --num-envs 4096 --no-peer --no-phases --out "$OUT/tt_levers.json"
  step formation 120 $TT --scenes formation --attentions sparse dense --settings fast fast-bf16 --num-envs 4096 \
    --no-peer --no-phases --out "$OUT/tt_formation.json"
  step b1024 120 $TT --scenes coverage soccer --attentions sparse sparsemax --settings fast --num-envs 1024 \
    --no-phases --out "$OUT/tt_1024.json"
  step mb8 80 python3 bench/train_throughput.py --num-minibatches 8 --scenes coverage --attentions sparse \
    --settings fast --num-envs 4096 --no-peer --no-phases --out "$OUT/tt_mb8.json"
  XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" \
    step cmdbuf 80 $TT --scenes coverage --attentions sparse --settings fast --num-envs 4096 --no-peer \
    --no-phases --out "$OUT/tt_cmdbuf.json"
fi
