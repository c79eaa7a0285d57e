"""The run's typed config tree: env, network, learner, run; its presets; its JSON form.

    cfg = config.preset("ppo", "smoke")                       # a whole Config
    cfg = dataclasses.replace(cfg, env=EnvSpec("coverage"))
    config.write(run_dir / "config.json", cfg); config.read(run_dir / "config.json") == cfg

``tyro`` reads the tree from the command line (``swarm_mjx.driver.main``) with every field a flat
``--kebab-case`` flag (``--scene``, ``--num-envs``, ``--hidden``, ...). ``config.json`` is the tree as JSON
(plus ``algo``, which picks the learner's and its network's types on the way back), so a resumed run is
the run that was started.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

import jax
import tyro

import swarm_mjx
from swarm_mjx import runs
from swarm_mjx.learners import LEARNERS
from swarm_mjx.learners.maac import MAACConfig, MAACNetwork
from swarm_mjx.learners.ppo import GNNConfig
from swarm_mjx.ppo import PPOConfig


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """The scene and its sizes; every other scene setting is the scene's own default."""

    scene: str = "soccer"
    """A scene of ``swarm_mjx.scene_names()``: coverage, formation, soccer, or one registered since."""
    n_agents: int | None = None
    """Agents in the scene (soccer: both teams); default: the scene's own (30, 20, 20)."""
    episode_length: int | None = None
    """Control steps per episode; default: the scene's own."""
    push_levels: tuple[float, ...] | None = None
    """Discrete actions' push strengths as fractions of the force (``EnvConfig.push_levels``), e.g. ``1.0 0.25``
    for Discrete(9); default: the scene's own, ``(1.0,)``, Discrete(5). An experiment's option, not the paper's."""

    def __post_init__(self):
        if self.push_levels is not None:  # JSON gives a list; the tree compares and hashes as a tuple
            levels = tuple(self.push_levels)
            object.__setattr__(self, "push_levels", None if levels == (1.0,) else levels)  # the default: None

    def overrides(self) -> dict[str, Any]:
        sizes = {"n_agents": self.n_agents, "episode_length": self.episode_length, "push_levels": self.push_levels}
        return {k: v for k, v in sizes.items() if v is not None}

    def make(self):
        """The env; ValueError for an unknown scene or a size it cannot take."""
        return swarm_mjx.make(self.scene, **self.overrides())

    def at_size(self, n: int | None) -> EnvSpec:
        """This env with ``n`` agents (None: as it is)."""
        return self if n is None else dataclasses.replace(self, n_agents=n)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Seeds, the run folder, chunking, the final evaluation and video."""

    seed: int = 0
    num_seeds: int = 1
    """Seeds trained together in one vmapped program."""
    out: Path | None = None
    """Run folder; default runs/<scene>-<network label>-<time>."""
    eval_episodes: int = 16
    """Greedy evaluation episodes at the end."""
    video: bool = True
    """Write rollout.mp4 of an episode at the end."""
    video_policy: Literal["greedy", "sampled"] = "greedy"
    """What the video's agents do: the policy's argmax (as the evaluation scores it), or actions sampled from
    it (as training acts). Early in training the argmax of a nearly uniform policy is one fixed direction for
    every agent, which films agents running into a wall; the sampled policy shows what has been learned."""
    updates_per_call: int | None = None
    """Updates per jitted call (logging and checkpoints happen between calls); default: about 1/20 of the run."""
    exact_checkpoint: bool = True
    """Save the exact orbax checkpoint (environment state included, for a bitwise-exact ``--resume``) after each
    call, beside the portable one, which is always saved. Off: the portable checkpoint alone, which a resume
    continues with fresh episodes. A campaign turns it off: its calls return only the portable checkpoints, and
    the exact one (about 100 MiB for 3 seeds of 2,048 coverage-10 envs) would be written every call for nothing."""
    devices: int | None = None
    """Devices to shard the environments over (data parallel; PPO); default: all local devices."""
    eval_interval: int = 320
    """Training episodes (ended across envs, mean over seeds) between greedy evaluations, as the paper
    evaluates; each is logged to eval.jsonl at the first chunk boundary past the mark. 0: none."""
    eval_interval_episodes: int = 30
    """Greedy episodes per seed in each of those evaluations (one batched jitted rollout)."""
    init_from: Path | None = None
    """Start from the parameters of this run folder's portable checkpoint (or of a ``.npz`` one, or of a shipped
    policy: ``pretrained:NAME``, ``python -m swarm_mjx.pretrained`` lists them): a new run with its own optimiser,
    counters and episodes (a warm start: fine-tuning, or a curriculum over n, since the network does not depend
    on n). Its network config must be this run's; the scene's size may differ."""

    def validate(self) -> None:
        if self.video_policy not in ("greedy", "sampled"):
            raise ValueError(f"video_policy must be 'greedy' or 'sampled', got {self.video_policy!r}")
        for name in ("num_seeds", "eval_episodes", "updates_per_call", "devices", "eval_interval_episodes"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.eval_interval, int) or self.eval_interval < 0:
            raise ValueError(f"eval_interval must be an integer >= 0, got {self.eval_interval!r}")


@dataclasses.dataclass(frozen=True)
class Config:
    """Train swarm policies on MuJoCo MJX. Presets are whole configs; flags override their fields."""

    algo: tyro.conf.Suppress[str] = "ppo"
    """The learner (a key of ``swarm_mjx.learners.LEARNERS``); set by the entry point, not a flag."""
    preset: tyro.conf.Suppress[str] = "custom"
    """The preset this config started from (``cpu``: the small run of a machine without a GPU)."""
    env: EnvSpec = dataclasses.field(default_factory=EnvSpec)
    network: GNNConfig | MAACNetwork = dataclasses.field(default_factory=GNNConfig)
    learner: PPOConfig | MAACConfig = dataclasses.field(default_factory=PPOConfig)
    run: RunConfig = dataclasses.field(default_factory=RunConfig)

    def validate(self) -> None:
        """Every field that can be checked without building the env; ValueError naming it."""
        if self.algo not in LEARNERS:
            raise ValueError(f"unknown learner {self.algo!r}; valid: {sorted(LEARNERS)}")
        spec = LEARNERS[self.algo]
        for part, want in (("network", spec.network), ("learner", spec.config)):
            got = type(getattr(self, part))
            if got is not want:
                raise ValueError(f"{self.algo} needs a {want.__name__} {part}, got {got.__name__}")
        if self.env.scene not in swarm_mjx.scene_names():
            raise ValueError(f"unknown scene {self.env.scene!r}; valid scenes: {', '.join(swarm_mjx.scene_names())}")
        swarm_mjx.config_for(self.env.scene, **self.env.overrides()).validate()
        self.network.validate()
        self.run.validate()


# ----- presets ----------------------------------------------------------------------------------------
_SMOKE_ENV = EnvSpec(n_agents=4, episode_length=10)

PRESETS: dict[str, dict[str, Config]] = {
    "ppo": {
        "gpu": Config(
            "ppo",
            "gpu",
            network=GNNConfig(hidden=128),
            learner=PPOConfig(num_envs=2048, num_steps=32, total_steps=20_000_000, update_epochs=4, num_minibatches=32),
            run=RunConfig(eval_episodes=256),
        ),
        "cpu": Config(
            "ppo",
            "cpu",
            # 6.4-7.1 min on two free CPU cores, video included (README, 2026-12-22): 4 agents (soccer 2 v 2),
            # 50-step episodes, 393,216 env steps at the sparse GNN's ~1,350 env steps/s there, two epochs of four
            # minibatches: its greedy team beats random and scripted play in each of three seeds (RESULTS).
            env=EnvSpec(n_agents=4, episode_length=50),
            network=GNNConfig(hidden=64),
            learner=PPOConfig(
                num_envs=64,
                num_steps=32,
                total_steps=64 * 32 * 192,
                update_epochs=2,
                num_minibatches=4,
                learning_rate=1e-3,
            ),
            # Sampled actions: a greedy self-play game sets one deterministic policy against itself and is mostly
            # a draw (eval.json); sampled play films more of the game.
            run=RunConfig(eval_episodes=32, video_policy="sampled"),
        ),
        "paper": Config(
            "ppo",
            "paper",
            network=GNNConfig(hidden=128),
            learner=PPOConfig(num_envs=32, num_steps=128, total_steps=2_000_000, update_epochs=4, num_minibatches=4),
            run=RunConfig(eval_episodes=64),
        ),
        "smoke": Config(
            "ppo",
            "smoke",
            env=_SMOKE_ENV,
            network=GNNConfig(hidden=32),
            learner=PPOConfig(num_envs=4, num_steps=8, total_steps=64, update_epochs=1, num_minibatches=2),
            run=RunConfig(eval_episodes=4),
        ),
    },
    "maac": {
        "gpu": Config(
            "maac",
            "gpu",
            network=MAACNetwork(128, 128),
            learner=MAACConfig(
                num_envs=64, rollout_steps=25, gradient_steps=64, total_steps=5_000_000, buffer_size=1_000_000
            ),
            run=RunConfig(eval_episodes=256),
        ),
        "cpu": Config(
            "maac",
            "cpu",
            network=MAACNetwork(128, 128),
            learner=MAACConfig(
                num_envs=12,
                rollout_steps=8,
                gradient_steps=4,
                total_steps=12 * 8 * 200,
                buffer_size=20_000,
                batch_size=256,
            ),
            run=RunConfig(eval_episodes=16),
        ),
        "smoke": Config(
            "maac",
            "smoke",
            env=_SMOKE_ENV,
            network=MAACNetwork(32, 32),
            learner=MAACConfig(
                num_envs=4,
                rollout_steps=5,
                gradient_steps=2,
                total_steps=4 * 5 * 4,
                buffer_size=1_000,
                batch_size=32,
                learning_starts=20,
            ),
            run=RunConfig(eval_episodes=4),
        ),
    },
}
"""Per learner, whole configs by name; ``preset(algo, "default")`` is ``gpu`` on a GPU, else ``cpu``."""


def preset_names(algo: str) -> tuple[str, ...]:
    return ("default", *(name for name in PRESETS[algo] if name not in ("gpu", "cpu")))


def preset(algo: str, name: str = "default") -> Config:
    """The preset ``name`` of learner ``algo``; ``default`` is the machine's: the GPU's width, or a small run."""
    if algo not in PRESETS:
        raise ValueError(f"unknown learner {algo!r}; valid: {sorted(PRESETS)}")
    if name == "default":
        name = "gpu" if jax.default_backend() == "gpu" else "cpu"
    if name not in PRESETS[algo]:
        raise ValueError(f"unknown preset {name!r} for {algo}; valid: {', '.join(preset_names(algo))}")
    return PRESETS[algo][name]


# ----- JSON -------------------------------------------------------------------------------------------
_PATHS = ("out", "init_from")
"""The run fields that are paths (strings in JSON)."""


def to_dict(cfg: Config) -> dict[str, Any]:
    """The tree as plain JSON values (paths as strings)."""
    out = dataclasses.asdict(cfg)
    for name in _PATHS:
        value = getattr(cfg.run, name)
        out["run"][name] = None if value is None else str(value)
    return out


def from_dict(d: dict[str, Any]) -> Config:
    """The tree back from ``to_dict``; ValueError naming what does not fit."""
    try:
        spec = LEARNERS[d["algo"]]
        run = dict(d["run"])
        for name in _PATHS:
            run[name] = None if run.get(name) is None else Path(run[name])
        return Config(
            algo=d["algo"],
            preset=d["preset"],
            env=EnvSpec(**d["env"]),
            network=spec.network(**d["network"]),
            learner=spec.config(**d["learner"]),
            run=RunConfig(**run),
        )
    except (KeyError, TypeError) as err:
        raise ValueError(f"not a swarm_mjx config tree (an older run folder's, or edited): {err}") from err


def write(path: Path, cfg: Config) -> None:
    runs.write_json(path, to_dict(cfg))


def read(path: Path) -> Config:
    """The config.json at ``path``; ValueError naming the file if it is not a config tree."""
    try:
        return from_dict(runs.read_json(path))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def flag(path: str) -> str:
    """The command-line flag of a field path ``"learner.num_envs"``: ``--num-envs``."""
    return "--" + path.rsplit(".", 1)[-1].replace("_", "-")


def differences(a: Config, b: Config) -> list[str]:
    """The field paths (``"learner.num_envs"``) whose values differ between two trees."""

    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    left, right = dict(flat(to_dict(a))), dict(flat(to_dict(b)))
    return sorted(k for k in left.keys() | right.keys() if left.get(k) != right.get(k))
