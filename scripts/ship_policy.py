"""Ship a trained run's policy inside the package (``swarm_mjx/policies/NAME.npz``: seed 0's parameters, the
run's config and a note), for ``python -m swarm_mjx.render --pretrained NAME`` and ``--init-from
pretrained:NAME``. Say in the note where it was trained and what it does, with the command that measured it.

    python scripts/ship_policy.py runs/soccer-sparse-... soccer --note "2 v 2, 1M env steps on a 2-core CPU; ..."
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_mjx import pretrained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a trained run folder (train/ppo_mjx.py --out)")
    parser.add_argument("name", help="the shipped policy's name, e.g. soccer, coverage")
    parser.add_argument("--note", required=True, help="where it was trained and what it does")
    args = parser.parse_args()
    out = pretrained.ship(args.run, args.name, args.note)
    print(f"wrote {out} ({out.stat().st_size / 2**20:.2f} MiB)")
    print(pretrained.describe(args.name))


if __name__ == "__main__":
    main()
