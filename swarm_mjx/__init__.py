"""swarm_mjx: large-swarm multi-agent RL scenes on MuJoCo MJX (Sun, Shen & How, IROS 2020)."""

from swarm_mjx.env import EnvConfig, Obs, State, SwarmEnv
from swarm_mjx.registry import SCENES, config_for, make, register, scene_names, unregister

__version__ = "0.1.0"
__all__ = [
    "SCENES",
    "EnvConfig",
    "Obs",
    "State",
    "SwarmEnv",
    "config_for",
    "make",
    "register",
    "scene_names",
    "unregister",
]


def __getattr__(name: str):
    # Optional parts load on first use, so `import swarm_mjx` needs neither pettingzoo nor mediapy.
    lazy = ("pettingzoo", "wrappers", "cpu", "render", "nn", "ppo", "evaluate", "acting", "learners", "sharding")
    if name in (*lazy, "config", "driver", "restore", "runs"):
        import importlib

        return importlib.import_module(f"swarm_mjx.{name}")
    raise AttributeError(f"module 'swarm_mjx' has no attribute {name!r}")
