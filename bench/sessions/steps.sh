# What the GPU session scripts share (sourced): TOTAL_S, OUT and PART from the environment, a work folder $W,
# `step NAME LIMIT_S command...` (run under the smaller of LIMIT_S and the time left of TOTAL_S, its log and exit
# status into $W, then $W packed into ONE $OUT/results.tar, since a call returns at most 8 files), the training
# benchmark's common arguments ($TT, $Q) and the card's name into $W/gpu.txt.
set -u
OUT=${OUT:-bench/results/session}
TOTAL_S=${TOTAL_S:-560}
PART=${PART:-1}
W=$(mktemp -d)
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$PWD/.jax-cache}
T0=$SECONDS
left() { local l=$((TOTAL_S - 10 - (SECONDS - T0))); echo $((l < $1 ? l : $1)); }
step() {  # step NAME LIMIT_S command...: run with the smaller of LIMIT_S and the time left, then pack $W
  local name=$1 lim; lim=$(left "$2"); shift 2
  [ "$lim" -gt 30 ] || { echo "skipped $name (no time left)"; return; }
  echo "== $name (limit ${lim}s)"
  timeout -s TERM "$lim" "$@" 2>&1 | grep -v -i warp | tee "$W/$name.log"
  echo "${PIPESTATUS[0]}" >"$W/$name.rc"  # 124: cut at its limit
  tar -C "$W" -cf "$OUT/results.tar.tmp" . && mv "$OUT/results.tar.tmp" "$OUT/results.tar"
}
TT="python3 bench/train_throughput.py --num-steps 32 --num-minibatches 32"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$W/gpu.txt"
Q="--no-peer --no-phases --no-analysis --num-envs 4096"
