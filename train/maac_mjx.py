"""Train swarm policies with MAAC (actor-attention-critic, Iqbal & Sha 2019) on MuJoCo MJX.

python train/maac_mjx.py --scene coverage                   # GPU: a long run; CPU: a few minutes
python train/maac_mjx.py --scene soccer --num-seeds 3       # one self-play policy for both teams
python train/maac_mjx.py --preset smoke --scene formation   # seconds, for checking an install

Writes the same run folder as train/ppo_mjx.py (config.json with "algo": "maac", metrics.jsonl,
checkpoints/, learning_curve.png, eval.json, attention.png, rollout.mp4); see docs/MAAC.md.
"""

from __future__ import annotations

import sys

from swarm_mjx import driver, render

if __name__ == "__main__":
    render.use_gl_backend()  # MUJOCO_GL: egl with a GPU, else osmesa (unless already set)
    sys.exit(driver.main("maac", description=__doc__))
