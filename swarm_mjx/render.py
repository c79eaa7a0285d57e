"""Headless MP4s of swarm rollouts, with the communication graph drawn into the MuJoCo scene.

    roll = render.rollout(env, render.random_policy(env), key, steps=50)          # arrays [T, B, ...]
    frames = render.render_frames(env, *render.select_env((roll.qpos, roll.mocap_pos), 0))  # uint8 [T, H, W, 3]
    render.render_rollout(env, qpos, mocap_pos, "rollout.mp4", attention=att, captions=caps)

    python -m swarm_mjx.render --scene coverage --steps 20 --out rollout.mp4

One frame per control step, drawn through the scene's ``top`` camera from an ``MjData`` rebuilt on the
host (``qpos``, ``mocap_pos``, ``mj_forward``). Attention weights [T, N, N] become line geoms appended to
MuJoCo's own ``MjvScene``; captions are drawn onto the pixels with Pillow. ``MUJOCO_GL`` is chosen by the
command line's ``main()`` only (egl with an NVIDIA GPU, else osmesa); the library honours whatever value
it holds when a renderer is made. docs/RENDERING.md has the details.
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import shutil
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import swarm_mjx
from swarm_mjx import acting, pretrained, restore
from swarm_mjx.acting import Policy, Rollout, rollout  # the one rollout loop, under its name here as before

# Debian packages that provide each headless GL backend.
GL_PACKAGES = {"osmesa": "libosmesa6", "egl": "libegl1", "glfw": "libglfw3"}
# The MuJoCo module whose GLContext each MUJOCO_GL value binds (Linux; anything else is GLFW).
_GL_MODULES = {"osmesa": "mujoco.osmesa", "egl": "mujoco.egl"}
_GL_CONTEXT_MODULE = "mujoco.rendering.classic.gl_context"

EDGE_RGBA = (0.95, 0.45, 0.0)
"""Edge colour (amber: apart from the team colours, the black landmarks and ball, and both floors)."""
EDGE_HEIGHT = 0.01
"""Edges run this far above the floor: over landmarks and goals, under the agents' spheres."""
EDGE_ALPHA = (0.3, 0.95)
"""Edge opacity at weight 0+ and 1. Below 1 on purpose: MuJoCo lights opaque lines (amber turns yellow)."""


# ----- GL backend ---------------------------------------------------------------------------------
def default_gl_backend() -> str:
    """``MUJOCO_GL`` if the user set it, else ``egl`` where an NVIDIA GPU is visible, else ``osmesa``."""
    chosen = os.environ.get("MUJOCO_GL", "").strip()
    if chosen:
        return chosen
    gpu = os.path.exists("/dev/nvidia0") or shutil.which("nvidia-smi") is not None
    return "egl" if gpu else "osmesa"


def use_gl_backend(backend: str | None = None) -> str:
    """For entry points only: set ``MUJOCO_GL`` (unless the user already did) and return its value."""
    if not os.environ.get("MUJOCO_GL", "").strip():
        os.environ["MUJOCO_GL"] = backend or default_gl_backend()
    return os.environ["MUJOCO_GL"]


def _bind_gl_context() -> None:
    """Make MuJoCo's renderer use the GL context that ``MUJOCO_GL`` names *now*.

    MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported; ``import swarm_mjx`` (or a
    pytest conftest) usually comes before an entry point or test sets it, which would leave GLFW bound
    on a headless machine. Re-importing MuJoCo's small ``gl_context`` module rebinds it; the renderer
    looks the class up there each time it makes a context.
    """
    if platform.system() != "Linux":
        return
    want = os.environ.get("MUJOCO_GL", "").lower().strip()
    module = sys.modules.get(_GL_CONTEXT_MODULE)
    if module is None:  # its import failed inside ``import mujoco``: retry it to surface the reason
        importlib.import_module(_GL_CONTEXT_MODULE)
        return
    bound = getattr(getattr(module, "GLContext", None), "__module__", None)
    if bound != _GL_MODULES.get(want, "mujoco.glfw"):
        importlib.reload(module)


def _describe(err: BaseException) -> str:
    try:  # PyOpenGL's EGLError can fail to turn itself into a string
        text = str(err)
    except Exception:
        text = ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def gl_error_message(backend: str, err: BaseException) -> str:
    """The message for a GL backend that did not load: what was tried, which Debian package provides it."""
    name = backend.lower().strip() or "glfw"
    headless = (
        "For headless rendering use MUJOCO_GL=egl on a GPU machine (Debian package libegl1 and the NVIDIA "
        "driver) or MUJOCO_GL=osmesa on a CPU machine (Debian package libosmesa6: apt-get install libosmesa6)."
    )
    if name in ("osmesa", "egl"):
        hint = f"MUJOCO_GL={name} needs the Debian package {GL_PACKAGES[name]} (apt-get install {GL_PACKAGES[name]})."
    elif name in ("glfw", "enable", "enabled", "on", "true", "1", "glx"):
        hint = f"MUJOCO_GL={name} opens a window: it needs a display and {GL_PACKAGES['glfw']}."
    else:
        hint = f"MUJOCO_GL={name!r} is not a backend MuJoCo knows (osmesa, egl, glfw)."
    return f"MuJoCo could not create an OpenGL context with MUJOCO_GL={name!r} ({_describe(err)}). {hint} {headless}"


def check_frame_size(model: mujoco.MjModel, width, height) -> None:
    """ValueError unless ``width`` and ``height`` are integers in [1, the model's offscreen buffer]."""
    limits = {"width": model.vis.global_.offwidth, "height": model.vis.global_.offheight}
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 1 <= value <= limits[name]:
            raise ValueError(
                f"{name} must be an integer in [1, {limits[name]}] (the model's offscreen buffer), got {value!r}"
            )


def make_renderer(model: mujoco.MjModel, height: int, width: int, max_geom: int = 10_000) -> mujoco.Renderer:
    """``mujoco.Renderer`` for ``model``; a GL backend that fails to load raises a RuntimeError saying
    which backend was tried and which Debian package provides it. A size outside [1, the model's
    offscreen buffer] is a ValueError, checked first (MuJoCo's own error for 0 would read as a GL one)."""
    check_frame_size(model, width, height)
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        _bind_gl_context()
        renderer_cls = getattr(mujoco, "Renderer", None)
        if renderer_cls is None:  # ``import mujoco`` swallowed an ImportError of its GL modules
            from mujoco.rendering.classic.renderer import Renderer as renderer_cls
        return renderer_cls(model, height, width, max_geom=max_geom)
    except ValueError:
        raise
    except Exception as err:  # ImportError, OpenGL/EGL errors, mujoco.FatalError: all mean "no GL"
        raise RuntimeError(gl_error_message(backend, err)) from err


# ----- rollouts -----------------------------------------------------------------------------------
def random_policy(env, graph: str = "none") -> Policy:
    """Uniformly random actions. ``graph="adjacency"`` also returns the allowed-neighbour graph
    (``obs.adjacency``, self excluded, each row normalised) as attention, to draw it."""
    n, k, continuous = env.n_agents, env.num_actions, env.config.continuous_actions
    if graph not in ("none", "adjacency"):
        raise ValueError(f"graph must be 'none' or 'adjacency', got {graph!r}")

    def policy(obs, key):
        shape = obs.self.shape[:-2]
        if continuous:
            actions = jax.random.uniform(key, (*shape, n, 2), jnp.float32, -1.0, 1.0)
        else:
            actions = jax.random.randint(key, (*shape, n), 0, k, jnp.int32)
        if graph == "none":
            return actions
        adj = obs.adjacency & ~jnp.eye(n, dtype=bool)
        weights = adj / jnp.maximum(adj.sum(-1, keepdims=True), 1)
        return actions, weights

    return policy


def select_env(tree, env_index: int):
    """Pick env ``env_index`` from batched arrays [T, B, ...] (any pytree of them) → [T, ...]."""

    def pick(x):
        x = np.asarray(x)
        if x.ndim < 2 or not -x.shape[1] <= env_index < x.shape[1]:
            raise IndexError(f"env_index {env_index} out of range for batched array of shape {x.shape}")
        return x[:, env_index]

    return jax.tree.map(pick, tree)


def captions_for(env, roll: Rollout, env_index: int = 0) -> list[str]:
    """One caption per frame of env ``env_index``: episode and step, reward (team 0's in a team game, whose
    rewards are zero-sum), and the tally of the scene's outcomes so far (the score, or the successes), each
    under its metric's name ("success 3", not the evaluation's "success_rate": it is a count)."""
    step = roll.episode_step[:, env_index]
    reward = roll.reward[:, env_index]  # [T, N]
    done = {metric: roll.metrics[metric][:, env_index] > 0 for metric in env.outcomes}
    teams = env.num_teams > 1
    out, episode, tally = [], 0, dict.fromkeys(done, 0)
    for t in range(len(step)):
        episode += int(t > 0 and step[t] == 0)
        head = f"{env.name} ep {episode} step {step[t]}"
        score = "  ".join(f"{name} {count}" for name, count in tally.items())
        if teams:
            out.append(f"{head}  r_team0 {reward[t][env.first_team].mean():+.3f}  {score}")
        else:
            out.append(f"{head}  reward {reward[t].mean():+.3f}  {score}")
        for k, flags in done.items():  # frame t shows the state before action t: count its outcome after
            tally[k] += int(flags[t])
    return out


# ----- drawing ------------------------------------------------------------------------------------
def _agent_geoms(env) -> np.ndarray:
    return np.array([env.mj_model.geom(f"{name}/body").id for name in env.agent_names])


def add_edges(scene: mujoco.MjvScene, pos: np.ndarray, weights: np.ndarray, max_width: float) -> int:
    """Append the communication graph to ``scene`` as MuJoCo line geoms; returns how many were drawn.

    ``pos`` [N, 3] agent centres; ``weights`` [N, N] in [0, 1]. For each i != j with weights[i, j] > 0, a
    line covers the half of the segment i-j next to agent i (i's attention to j), its width (1 to
    ``max_width`` pixels) and opacity growing with the weight; the half next to j carries weights[j, i].
    Exact zeros (and the diagonal) are not drawn. Stops at ``scene.maxgeom``.
    """
    # Lines, not capsules: flat colour, and about 8x cheaper to rasterise with OSMesa (380 edges at 480 px:
    # 0.03 s vs 0.22 s a frame).
    line = mujoco.mjtGeom.mjGEOM_LINE
    src, dst = np.nonzero((weights > 0) & ~np.eye(len(pos), dtype=bool))
    for k, (i, j) in enumerate(zip(src, dst, strict=True)):
        if scene.ngeom >= scene.maxgeom:
            warnings.warn(f"scene.maxgeom ({scene.maxgeom}) reached: {len(src) - k} edges not drawn", stacklevel=2)
            return k
        w = float(weights[i, j])
        start = np.array([pos[i, 0], pos[i, 1], EDGE_HEIGHT])
        end = np.array([(pos[i, 0] + pos[j, 0]) / 2, (pos[i, 1] + pos[j, 1]) / 2, EDGE_HEIGHT])
        rgba = np.array([*EDGE_RGBA, EDGE_ALPHA[0] + (EDGE_ALPHA[1] - EDGE_ALPHA[0]) * w], np.float32)
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, line, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
        mujoco.mjv_connector(geom, line, 1.0 + (max_width - 1.0) * w, start, end)
        scene.ngeom += 1
    return len(src)


def _normalise_attention(attention, t_max: int, n: int) -> np.ndarray:
    att = np.asarray(attention, dtype=np.float64)
    if att.shape != (t_max, n, n):
        raise ValueError(f"attention must have shape [T, N, N] = {(t_max, n, n)}, got {att.shape}")
    att = np.where(np.isfinite(att), att, 0.0)
    top = att.max() if att.size else 0.0
    return np.clip(att / max(1.0, top), 0.0, 1.0)  # weights above 1: scaled by the rollout's largest


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size
        return ImageFont.load_default()


def draw_caption(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` [H, W, 3] uint8 with ``text`` in white on a translucent dark band along its top."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame).convert("RGBA")
    height = img.height
    font = _font(max(8, height // 32))
    band = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(band)
    pad = max(2, height // 120)
    _, _, _, bottom = draw.textbbox((pad, pad), text, font=font)
    draw.rectangle((0, 0, img.width, bottom + pad), fill=(0, 0, 0, 140))
    draw.text((pad, pad), text, fill=(255, 255, 255, 255), font=font)
    return np.asarray(Image.alpha_composite(img, band).convert("RGB"))


def render_frames(
    env,
    qpos,
    mocap_pos,
    *,
    attention=None,
    captions: Sequence[str] | None = None,
    width: int = 480,
    height: int = 480,
    camera: str = "top",
) -> np.ndarray:
    """uint8 [T, H, W, 3]: one frame per control step of ONE env.

    ``qpos`` [T, nq], ``mocap_pos`` [T, nmocap, 3] (numpy or jax; ``select_env`` picks one env of a
    batch); ``attention`` [T, N, N] optional edge weights (row i: agent i's weights on the others);
    ``captions`` one string per frame.
    """
    model = env.mj_model
    qpos = np.asarray(qpos, dtype=np.float64)
    t_max = qpos.shape[0]
    mocap_pos = np.asarray(mocap_pos, dtype=np.float64).reshape(t_max, model.nmocap, 3)
    if qpos.shape != (t_max, model.nq):
        raise ValueError(f"qpos must have shape [T, nq] = [T, {model.nq}], got {qpos.shape}")
    if captions is not None and len(captions) != t_max:
        raise ValueError(f"captions: expected {t_max} strings (one per frame), got {len(captions)}")
    cameras = [model.camera(i).name for i in range(model.ncam)]
    if camera not in cameras:
        raise ValueError(f"camera {camera!r} not in {env.name}'s model; cameras: {cameras}")
    n = env.n_agents
    att = None if attention is None else _normalise_attention(attention, t_max, n)
    max_geom = model.ngeom + model.nsite + 64 + (n * (n - 1) if att is not None else 0)
    agent_geoms = _agent_geoms(env)
    max_width = max(2.0, 6.0 * height / 480)  # pixels: 6 px at 480 px frames

    data = mujoco.MjData(model)
    renderer = make_renderer(model, height, width, max_geom=max_geom)  # checks the size first
    frames = np.empty((t_max, height, width, 3), np.uint8)
    try:
        for t in range(t_max):
            data.qpos[:] = qpos[t]
            data.mocap_pos[:] = mocap_pos[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            if att is not None:
                add_edges(renderer.scene, data.geom_xpos[agent_geoms], att[t], max_width)
            frame = renderer.render()
            frames[t] = frame if captions is None else draw_caption(frame, captions[t])
    finally:
        renderer.close()
    return frames


def _set_ffmpeg() -> None:
    import mediapy

    try:
        import imageio_ffmpeg
    except ImportError:  # fall back to the system's ffmpeg (mediapy's default: "ffmpeg" on PATH)
        return
    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def write_video(path, frames: np.ndarray, fps: float) -> Path:
    """Write uint8 [T, H, W, 3] frames as an H.264 MP4 with mediapy (imageio-ffmpeg's ffmpeg if present)."""
    import mediapy

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [T, H, W, 3], got {frames.dtype} {frames.shape}")
    if frames.shape[1] % 2 or frames.shape[2] % 2:
        raise ValueError(f"H.264 (yuv420p) needs an even width and height, got {frames.shape[2]}x{frames.shape[1]}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _set_ffmpeg()
    mediapy.write_video(path, frames, fps=fps)
    return path


def render_rollout(
    env,
    qpos,
    mocap_pos,
    path,
    *,
    attention=None,
    captions: Sequence[str] | None = None,
    width: int = 480,
    height: int = 480,
    fps: float | None = None,
    camera: str = "top",
) -> Path:
    """Render ONE env's rollout (``qpos`` [T, nq], ``mocap_pos`` [T, nmocap, 3]) to an MP4 at ``path``,
    one frame per control step at ``fps`` (default: 1 / control_dt). Returns the path."""
    frames = render_frames(
        env, qpos, mocap_pos, attention=attention, captions=captions, width=width, height=height, camera=camera
    )
    return write_video(path, frames, fps=fps if fps is not None else round(1.0 / env.config.control_dt))


# ----- command line -------------------------------------------------------------------------------
def load_policy(run_dir: Path, sampled: bool = False):
    """(env, policy returning its communication graph) of a trained run folder's latest checkpoint: greedy,
    or (``sampled``) drawing its actions from the policy.

    The run's own config builds the env, so the scene and its size come from the run, not the flags.
    """
    env, net, params, _ = restore.load_run(run_dir)
    return env, acting.make_policy(net, params, sampled)


def main(argv: Sequence[str] | None = None) -> Path:
    p = argparse.ArgumentParser(
        prog="python -m swarm_mjx.render", description="Render a rollout of a swarm scene to MP4 (headless)."
    )
    p.add_argument("--scene", default="coverage", choices=swarm_mjx.scene_names())
    p.add_argument("--steps", type=int, default=50, help="control steps, one frame each")
    p.add_argument("--out", type=Path, default=Path("rollout.mp4"))
    p.add_argument("--n-agents", type=int, default=None, help="default: the scene's own")
    p.add_argument("--comm-radius", type=float, default=None, help="agents further apart may not talk")
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--env-index", type=int, default=0, help="which of the --num-envs envs to draw")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--graph",
        choices=("none", "adjacency"),
        default="none",
        help="random policy: draw the allowed-communication graph (uniform weights over neighbours)",
    )
    p.add_argument(
        "--checkpoint", type=Path, default=None, metavar="RUN_DIR", help="a trained run (its config sets the scene)"
    )
    p.add_argument(
        "--pretrained",
        default=None,
        metavar="NAME",
        help="a policy shipped in the package, or a scene's name for its best one (python -m swarm_mjx.pretrained "
        "lists them); --n-agents resizes it",
    )
    p.add_argument(
        "--policy",
        choices=("greedy", "sampled"),
        default="greedy",
        help="with --checkpoint: the policy's argmax, or actions sampled from it (as training acts)",
    )
    args = p.parse_args(argv)
    for flag, value in (("--steps", args.steps), ("--num-envs", args.num_envs)):
        if value < 1:
            p.error(f"{flag} must be >= 1, got {value}")
    for flag, value in (("--width", args.width), ("--height", args.height)):
        if value < 2 or value % 2:
            p.error(f"{flag} must be an even number of pixels >= 2 (H.264 needs even sizes), got {value}")
    if args.checkpoint is not None and args.pretrained is not None:
        p.error("--checkpoint and --pretrained both name a policy: pass one")
    if args.policy != "greedy" and args.checkpoint is None and args.pretrained is None:
        p.error(
            "--policy applies to a trained policy: pass --checkpoint RUN_DIR or --pretrained NAME "
            "(the random policy samples already)"
        )
    if not 0 <= args.env_index < args.num_envs:
        p.error(f"--env-index must lie in [0, --num-envs={args.num_envs}), got {args.env_index}")
    backend = use_gl_backend()

    overrides = {"n_agents": args.n_agents} if args.n_agents is not None else {}
    if args.comm_radius is not None:
        overrides["comm_radius"] = args.comm_radius
    try:
        env = swarm_mjx.make(args.scene, **overrides)
    except ValueError as err:
        p.error(str(err))
    sampled = args.policy == "sampled"
    if args.checkpoint is not None:
        try:
            env, policy = load_policy(args.checkpoint, sampled=sampled)
        except (FileNotFoundError, ValueError) as err:
            p.error(str(err))
    elif args.pretrained is not None:
        try:
            env, net, params, _ = pretrained.load(args.pretrained, args.n_agents)
        except ValueError as err:
            p.error(f"--pretrained: {err}")
        policy = acting.make_policy(net, params, sampled)
    else:
        policy = random_policy(env, graph=args.graph)
    try:
        check_frame_size(env.mj_model, args.width, args.height)
    except ValueError as err:
        p.error(f"--{err}")
    roll = rollout(env, policy, jax.random.PRNGKey(args.seed), args.steps, args.num_envs)
    qpos, mocap = select_env((roll.qpos, roll.mocap_pos), args.env_index)
    attention = None if roll.attention is None else select_env(roll.attention, args.env_index)
    path = render_rollout(
        env,
        qpos,
        mocap,
        args.out,
        attention=attention,
        captions=captions_for(env, roll, args.env_index),
        width=args.width,
        height=args.height,
    )
    print(f"wrote {path} ({args.steps} frames, {args.width}x{args.height}, MUJOCO_GL={backend})")
    return path


if __name__ == "__main__":
    main()
