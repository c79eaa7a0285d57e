#!/usr/bin/env bash
# Sets up a fresh machine for swarm_mjx: the Debian packages headless CPU rendering needs, then the
# package itself with its dev extra. Safe to run again; it skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq >/dev/null && apt-get install -y -qq libosmesa6 >/dev/null
  else
    echo "note: OSMesa is missing; for rendering on a CPU machine run: sudo apt-get install libosmesa6" >&2
  fi
fi
python -m pip install -q --disable-pip-version-check -e ".[dev]"
