#!/usr/bin/env bash
# Shrink the mujoco and mujoco-mjx wheels in .whl/ (what ../shared/gpu/wheels.sh downloads) by leaving out what
# nothing here imports: mujoco/experimental/ (the studio viewer and its web client) and the Filament renderer (26.7 -> 8.9 MB) and
# mujoco/mjx/test_data/ (MJX's test models and meshes; 7.3 -> 0.9 MB). A device call carries the working tree and
# .whl together within 64 MiB; on 2026-12-22 the tracked tree (29 MiB, the campaign's committed checkpoints most of
# it) and the wheels (38 MiB) passed that and the call was refused. Each wheel's RECORD loses the removed files'
# lines, so pip installs it as it is. Run from the repository root (idempotent: a slim wheel is left as it is):
#   bash scripts/slim_mujoco_wheel.sh
set -euo pipefail

slim() {  # slim WHEEL PATH...: rebuild WHEEL without the files and folders PATH (paths inside the wheel)
  local wheel=$1 listing work record before path found=0
  shift
  listing=$(unzip -l "$wheel")  # not piped into grep -q: its early exit would fail the pipe (pipefail)
  for path in "$@"; do  # the space: not mujoco/include/mujoco/experimental/
    grep -qF " ${path%\*}" <<<"$listing" && found=1
  done
  if [ "$found" = 0 ]; then
    echo "$wheel: already slim"; return
  fi
  work=$(mktemp -d)
  unzip -q "$wheel" -d "$work"
  record=$(ls "$work"/*.dist-info/RECORD)
  for path in "$@"; do
    rm -rf "${work:?}/"$path  # unquoted: a path may be a glob
    awk -v p="${path%\*}" 'index($0, p) != 1' "$record" >"$record.new" && mv "$record.new" "$record"
  done
  before=$(stat -c %s "$wheel")
  rm "$wheel"
  (cd "$work" && zip -q -9 -r "$OLDPWD/$wheel" .)
  rm -rf "$work"
  echo "$wheel: $before -> $(stat -c %s "$wheel") bytes"
}

# the studio viewer and Filament renderer (mujoco/__init__ imports neither; mjrf.py is the only importer of
# _render_filament); MJX's test models
slim "$(ls .whl/mujoco-[0-9]*.whl)" mujoco/experimental/ 'mujoco/_render_filament*' mujoco/mjrf.py
slim "$(ls .whl/mujoco_mjx-[0-9]*.whl)" mujoco/mjx/test_data/
