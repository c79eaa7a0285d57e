#!/usr/bin/env bash
# GPU session of 2026-12-14 (afternoon): what was run on the lent machine, in order. Results land in $OUT.
# Each step has its own time limit so that one slow step cannot take the others' time.
set -u
OUT=${OUT:-bench/results/session}
mkdir -p "$OUT"
FAST="pipeline=velocity substep_unroll=10 assignment_unroll=8"
CMDBUF="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
# 1. Each speed setting alone and together (coverage-30, batch 4096).
timeout -s TERM 170 python3 bench/env_throughput.py --suites levers --steps 50 --out "$OUT/env_levers.json" \
  --only "baseline" "pipeline='velocity' (" "pipeline='velocity', substep" "assignment_unroll=8" \
  "velocity + substep" "the same" "reference" "assignment alone, unroll 1" "assignment alone, unroll 8" \
  > "$OUT/env_levers.log" 2>&1
# 2. Every scene at batch 4096 beside JaxMARL with the fast settings.
timeout -s TERM 100 python3 bench/env_throughput.py --suites main --steps 100 --batches 4096 --all-batches-for none \
  --env-set $FAST --out "$OUT/env_main_fast.json" > "$OUT/env_main_fast.log" 2>&1
[ "${CMDBUF_STEP:-0}" = 1 ] || { grep -h -v -i warp "$OUT"/*.log; exit 0; }
# 3. XLA's command buffers (CUDA graphs) extended to while loops and conditionals.
XLA_FLAGS="$CMDBUF" timeout -s TERM 90 python3 bench/env_throughput.py --suites levers --steps 50 \
  --only "baseline" "velocity + substep" "assignment alone, unroll 1" "assignment alone, unroll 8" \
  --out "$OUT/env_levers_cmdbuf.json" > "$OUT/env_levers_cmdbuf.log" 2>&1
grep -h -v -i warp "$OUT"/*.log
