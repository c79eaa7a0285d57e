#!/usr/bin/env bash
# GPU session of 2026-12-14 (evening): one call, most wanted first, each step cut to the time left of
# TOTAL_S (a call may run 600 s). Results land in $OUT.
#   1. levers: each speed setting alone and together, coverage-30, batch 4096 (#3)
#   2. every scene at batch 4096 beside JaxMARL with the fast settings (#3's targets)
#   3. PPO training throughput, soccer 10 v 10, sparse and dense, 1024 envs (#7)
#   4. XLA command buffers (CUDA graphs) over while loops and conditionals, the levers' key rows
#   5. coverage n = 30 and 300 beside JaxMARL, batch 4096 (#3's scaling)
set -u
OUT=${OUT:-bench/results/session}
TOTAL_S=${TOTAL_S:-570}
mkdir -p "$OUT"
T0=$SECONDS
FAST="pipeline=velocity substep_unroll=10 assignment_unroll=8 assignment_warm_start=True"
CMDBUF="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
left() { local l=$((TOTAL_S - (SECONDS - T0))); echo $((l < $1 ? l : $1)); }
step() {  # step NAME LIMIT_S command...: run with the smaller of LIMIT_S and the time left
  local name=$1 lim; lim=$(left "$2"); shift 2
  [ "$lim" -gt 20 ] || { echo "skipped $name (no time left)"; return; }
  echo "== $name (limit ${lim}s)"
  timeout -s TERM "$lim" "$@" > "$OUT/$name.log" 2>&1; echo "rc=$?" >> "$OUT/$name.log"
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
step env_levers 170 python3 bench/env_throughput.py --suites levers --steps 50 --out "$OUT/env_levers.json" \
  --only "baseline" "warm_start" "velocity + substep" "nearest-agent" "assignment alone, unroll 1" \
  "assignment alone, unroll 8"
step env_main_fast 100 python3 bench/env_throughput.py --suites main --steps 100 --batches 4096 \
  --all-batches-for none --env-set $FAST --out "$OUT/env_main_fast.json"
step train_soccer 180 python3 bench/train_throughput.py --scenes soccer --attentions sparse dense --num-envs 1024 \
  --updates 2 --out "$OUT/train_throughput_soccer.json"
XLA_FLAGS="$CMDBUF" step env_levers_cmdbuf 100 python3 bench/env_throughput.py --suites levers --steps 50 \
  --only "baseline" "velocity + substep_unroll=10 + assignment_unroll=8 + warm" "assignment alone, unroll 1" \
  --out "$OUT/env_levers_cmdbuf.json"
step env_scaling 300 python3 bench/env_throughput.py --suites scaling --steps 50 --profile-batch 4096 \
  --sizes 30 300 --env-set $FAST --out "$OUT/env_scaling.json"
grep -h -v -i warp "$OUT"/*.log
