"""Train a swarm policy with PPO on MuJoCo MJX.

python train/ppo_mjx.py --scene soccer                      # GPU: full scene; CPU: a small run
python train/ppo_mjx.py --scene coverage --attention dense --num-seeds 3
python train/ppo_mjx.py --preset smoke --scene formation    # seconds, for checking an install
python train/ppo_mjx.py --resume runs/soccer-sparse-...     # continue from the latest checkpoint
"""

from __future__ import annotations

import sys

from swarm_mjx import driver, render

if __name__ == "__main__":
    render.use_gl_backend()  # MUJOCO_GL: egl with a GPU, else osmesa (unless already set)
    sys.exit(driver.main("ppo", description=__doc__))
