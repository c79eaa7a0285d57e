#!/usr/bin/env bash
# The campaign (#16) as a GPU call that can follow another on the same warm machine:
#   OUT=$OUT BUDGET=530 bash bench/sessions/campaign.sh       # carry .whl; MANIFEST= to change the grid
# Before the first call, on the CPU machine: `python train/campaign.py --device-trim --manifest "$MANIFEST"` (the
# tree keeps only the committed checkpoints the call needs, to fit the 64 MiB a call carries; --unpack untrims).
# Each call's working tree is a fresh copy of the CPU machine's, so a second campaign call would find results/ as
# it was before the first and train the same runs again; unpacking the first call's bundles on the CPU machine
# takes longer than the 30 s a machine stays warm. So this script first unpacks, into the copy's results/, the
# bundles that earlier calls on this machine left in .bundles/ (git-ignored: ignored files stay on a warm
# machine between calls), oldest first; then trains for BUDGET seconds; then keeps this call's bundles in
# .bundles/ as well. On the CPU machine, unpack every call's bundles in order, as usual: `--unpack` never rolls a
# run back and logs a call once, so bundles unpacked again change nothing.
set -u
BUDGET=${BUDGET:-530}
MANIFEST=${MANIFEST:-train/campaign-ladder.json}
OUT=${OUT:?OUT must name the folder the call returns}
# The cache's path is a part of a program's key (jax puts XLA's autotuning cache, under it, into the compile
# options; measured on jax 0.10.2): a fixed path, linked to the repo's ignored .jax-cache/, so that a program
# compiled in one call is found by a call whose copy of the repo lies elsewhere.
mkdir -p .bundles "$OUT" .jax-cache
if [ -z "${JAX_COMPILATION_CACHE_DIR:-}" ]; then
  ln -sfn "$PWD/.jax-cache" /tmp/swarm_mjx-jax-cache
  export JAX_COMPILATION_CACHE_DIR=/tmp/swarm_mjx-jax-cache
fi
# Compiled programs across calls: a call is compile-bound (a ladder run compiles for 130-160 s and trains for
# 30-60 s), and each session's machine starts with an empty cache. So the programs (and XLA's autotuning
# results) this call compiles come back as $OUT/jax-cache-<time>.tar; on the CPU machine
# `bash bench/sessions/gpu-cache.sh add` keeps the newest in .gpu-cache/ (git-ignored), which a later call
# carries (carry [".whl", ".gpu-cache"]) and which seeds this machine's cache here. A program is found only on
# the same kind of card, jax and XLA flags (the cache key holds them); one that is not found is compiled.
if [ -d .gpu-cache ]; then
  cp -rn .gpu-cache/. "$JAX_COMPILATION_CACHE_DIR"/
  echo "seeded the compilation cache with $(find .gpu-cache -type f | wc -l) carried files"
fi
touch .bundles/.call-start
# a TERM (the call's timeout) reaches the campaign too, which saves, bundles and exits; this shell then goes on
# to keep the bundles instead of dying with it
trap 'echo "signal: the campaign saves and bundles, then its bundles are kept"' TERM INT
earlier=(.bundles/bundle-*.tar.gz)
if [ -e "${earlier[0]}" ]; then
  echo "unpacking ${#earlier[@]} bundles of earlier calls on this machine"
  python3 train/campaign.py --unpack "${earlier[@]}" --manifest "$MANIFEST" || exit
fi
python3 train/campaign.py --budget "$BUDGET" --manifest "$MANIFEST" --bundle-out "$OUT"
rc=$?
cp "$OUT"/bundle-*.tar.gz .bundles/ 2>/dev/null
# This call's new cache files, newest first, in one file of at most 15 MiB, and only where the bundles leave
# room in what a call returns (8 files, 64 MiB together): the bundles come first.
files=$(find "$OUT" -type f | wc -l)
room=$(( (62 * 2**20 - $(du -sb "$OUT" | cut -f1)) ))
[ "$room" -gt $((15 * 2**20)) ] && room=$((15 * 2**20))
: >.bundles/.cache-list
if [ "$files" -lt 8 ] && [ "$room" -gt 0 ]; then
  (cd "$JAX_COMPILATION_CACHE_DIR" && find . -type f -newer "$OLDPWD/.bundles/.call-start" -printf '%T@ %s %P\n' |
    sort -rn | awk -v room="$room" '{ if (total + $2 + 1536 <= room) { total += $2 + 1536; print $3 } }' >"$OLDPWD/.bundles/.cache-list")
fi
if [ -s .bundles/.cache-list ]; then
  tar -cf "$OUT/jax-cache-$(date -u +%Y%m%dT%H%M%SZ).tar" -C "$JAX_COMPILATION_CACHE_DIR" -T .bundles/.cache-list &&
    echo "returned $(wc -l <.bundles/.cache-list) new compilation-cache files"
fi
exit $rc
