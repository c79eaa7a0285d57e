#!/usr/bin/env bash
# The GPU's compiled programs between calls (see bench/sessions/campaign.sh):
#   bash bench/sessions/gpu-cache.sh add /work/.device/N/jax-cache-*.tar   # on the CPU machine, after a call
# unpacks the files into .gpu-cache/ (git-ignored) and keeps the newest up to CAP_MIB (default 12: the tree a
# campaign call carries is 36 MiB trimmed and .whl 15 MiB, of 64 MiB), removing the oldest. A later campaign
# call carries it: carry [".whl", ".gpu-cache"].
set -eu
CAP_MIB=${CAP_MIB:-12}
[ "${1:-}" = add ] || { echo "usage: bash bench/sessions/gpu-cache.sh add FILE.tar..." >&2; exit 2; }
shift
mkdir -p .gpu-cache
for f in "$@"; do
  tar -xf "$f" -C .gpu-cache  # the files keep their times: newest is newest on the GPU machine
done
find .gpu-cache -type f -printf '%T@ %s %p\n' | sort -rn |
  awk -v cap=$((CAP_MIB * 2**20)) '{ if (total + $2 > cap) print $3; else total += $2 }' | xargs -r rm -f
find .gpu-cache -mindepth 1 -type d -empty -delete 2>/dev/null || true
echo ".gpu-cache: $(find .gpu-cache -type f | wc -l) files, $(du -sh .gpu-cache | cut -f1)"
