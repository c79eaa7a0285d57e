"""Rendering: MP4s that decode back frame for frame, the communication graph in the picture, a clear
error when no GL backend loads, and the command line."""

from __future__ import annotations

import os
import re

os.environ.setdefault("MUJOCO_GL", "osmesa")  # before MuJoCo makes a GL context (render rebinds it if needed)

import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

import swarm_mjx
from swarm_mjx import render

ROOT = Path(__file__).resolve().parents[1]


def _mediapy():
    import imageio_ffmpeg
    import mediapy

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    return mediapy


def _initial(env, seed: int):
    qpos, mocap = env.initial(jax.random.PRNGKey(seed))
    return np.asarray(qpos)[None], np.asarray(mocap)[None]


def test_rollout_mp4_decodes_to_one_frame_per_step(tmp_path):
    env = swarm_mjx.make("coverage", n_agents=4)
    steps = 6
    roll = render.rollout(env, render.random_policy(env), jax.random.PRNGKey(0), steps, num_envs=2)
    assert roll.qpos.shape == (steps, 2, env.mj_model.nq)
    assert roll.mocap_pos.shape == (steps, 2, env.mj_model.nmocap, 3)
    assert roll.attention is None
    qpos, mocap = render.select_env((roll.qpos, roll.mocap_pos), 1)
    np.testing.assert_array_equal(qpos, roll.qpos[:, 1])
    captions = render.captions_for(env, roll, 1)
    assert len(captions) == steps and captions[0].startswith("coverage ep 0 step 0")
    assert captions[0].endswith("success 0")  # a count under the metric's name, not "success_rate"

    path = render.render_rollout(env, qpos, mocap, tmp_path / "out" / "c.mp4", captions=captions, width=96, height=64)
    assert path.is_file()
    video = _mediapy().read_video(path)
    assert video.shape == (steps, 64, 96, 3) and video.dtype == np.uint8
    assert video.metadata.fps == pytest.approx(1.0 / env.config.control_dt)
    assert not all(np.array_equal(video[0], f) for f in video[1:]), "every frame identical: nothing moved"

    plain = render.render_frames(env, qpos, mocap, width=96, height=64)
    assert plain.shape == (steps, 64, 96, 3) and plain.dtype == np.uint8
    # Captions are drawn on a band along the top only: the bottom half is the same scene.
    with_caption = render.render_frames(env, qpos[:1], mocap[:1], captions=captions[:1], width=96, height=64)
    assert not np.array_equal(with_caption[0, :12], plain[0, :12])
    np.testing.assert_array_equal(with_caption[0, 32:], plain[0, 32:])


def _pixel(model, camera: str, xy, size: int) -> tuple[int, int]:
    """(row, col) of world point (x, y, 0) in a square image from an axis-aligned, downward camera."""
    cam = model.camera(camera)
    np.testing.assert_allclose(model.cam_quat[cam.id], [1, 0, 0, 0])  # looks down -z, image x = world x
    height = model.cam_pos[cam.id][2]
    metres = 2 * height * np.tan(np.deg2rad(model.cam_fovy[cam.id]) / 2)
    col = (xy[0] - model.cam_pos[cam.id][0]) / metres * size + size / 2
    row = size / 2 - (xy[1] - model.cam_pos[cam.id][1]) / metres * size
    return int(row), int(col)


def test_edges_drawn_only_for_nonzero_weights():
    env = swarm_mjx.make("coverage", n_agents=5)
    qpos, mocap = _initial(env, seed=4)
    pos = qpos[0, env._agent_qpos]  # [N, 2]
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    i, j = np.unravel_index(np.argmax(dist), dist.shape)
    size = 128

    base = render.render_frames(env, qpos, mocap, width=size, height=size)[0].astype(int)
    zeros = np.zeros((1, 5, 5))
    zero_frame = render.render_frames(env, qpos, mocap, attention=zeros, width=size, height=size)[0].astype(int)
    np.testing.assert_array_equal(zero_frame, base)  # exact zeros draw nothing

    one = zeros.copy()
    one[0, i, j] = 0.8  # i attends to j; j's weight on i stays zero
    edge = render.render_frames(env, qpos, mocap, attention=one, width=size, height=size)[0].astype(int)

    def changed(fractions):
        points = [_pixel(env.mj_model, "top", pos[i] + f * (pos[j] - pos[i]), size) for f in fractions]
        return np.mean([np.abs(edge[r, c] - base[r, c]).sum() > 30 for r, c in points])

    # The half of the segment next to i carries w_ij; the half next to j (w_ji = 0) is untouched.
    assert changed(np.linspace(0.15, 0.45, 9)) >= 0.8
    assert changed(np.linspace(0.6, 0.9, 7)) == 0.0
    assert np.abs(edge - base).sum(-1).astype(bool).sum() > 10


def test_edge_weight_sets_width(tmp_path):
    env = swarm_mjx.make("soccer", n_agents=4)
    qpos, mocap = _initial(env, seed=1)
    drawn = []
    for w in (0.05, 1.0):
        att = np.zeros((1, 4, 4))
        att[0, 0, 3] = w
        frame = render.render_frames(env, qpos, mocap, attention=att, width=128, height=128)[0].astype(int)
        drawn.append(frame)
    base = render.render_frames(env, qpos, mocap, width=128, height=128)[0].astype(int)
    thin, thick = (np.abs(f - base).sum(-1) > 30 for f in drawn)
    assert 0 < thin.sum() < thick.sum()


def test_attention_shape_is_checked():
    env = swarm_mjx.make("coverage", n_agents=4)
    qpos, mocap = _initial(env, seed=0)
    with pytest.raises(ValueError, match=r"\[T, N, N\]"):
        render.render_frames(env, qpos, mocap, attention=np.zeros((1, 3, 3)), width=64, height=64)
    with pytest.raises(ValueError, match="camera"):
        render.render_frames(env, qpos, mocap, camera="nope", width=64, height=64)


def test_missing_gl_backend_names_the_package(monkeypatch):
    # A subprocess with a backend that cannot work headless (GLFW without a display).
    script = textwrap.dedent(
        """
        import swarm_mjx
        from swarm_mjx import render
        try:
            render.make_renderer(swarm_mjx.make("coverage", n_agents=2).mj_model, 32, 32)
        except RuntimeError as err:
            print("ERROR:", err)
        else:
            print("RENDERER_OK")
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "glfw"
    out = subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "RENDERER_OK" not in out.stdout, "GLFW made a context without a display: this test's premise fails here"
    assert "ERROR:" in out.stdout and "MUJOCO_GL='glfw'" in out.stdout and "libosmesa6" in out.stdout, out.stdout

    # In process, whatever this machine has: a renderer that fails the way a missing EGL does.
    def no_egl(*args, **kwargs):
        raise ImportError("Unable to load EGL library")

    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(render, "_bind_gl_context", lambda: None)
    monkeypatch.setattr(mujoco, "Renderer", no_egl)
    with pytest.raises(RuntimeError, match="MUJOCO_GL='egl'.*libegl1") as info:
        render.make_renderer(swarm_mjx.make("coverage", n_agents=2).mj_model, 32, 32)
    assert "Unable to load EGL library" in str(info.value) and "libosmesa6" in str(info.value)


def test_default_gl_backend(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "glx")
    assert render.default_gl_backend() == "glx"  # the user's choice wins
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setattr(render.shutil, "which", lambda name: None)
    monkeypatch.setattr(render.os.path, "exists", lambda path: False)
    assert render.default_gl_backend() == "osmesa"
    monkeypatch.setattr(render.os.path, "exists", lambda path: path == "/dev/nvidia0")
    assert render.default_gl_backend() == "egl"
    assert render.use_gl_backend() == "egl" and os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert render.use_gl_backend("egl") == "osmesa"


def test_cli_writes_playable_mp4(tmp_path):
    out = tmp_path / "soccer.mp4"
    cmd = [sys.executable, "-m", "swarm_mjx.render", "--scene", "soccer", "--n-agents", "4", "--steps", "4"]
    cmd += ["--width", "64", "--height", "48", "--num-envs", "2", "--env-index", "1", "--graph", "adjacency"]
    cmd += ["--out", str(out)]
    env = {**os.environ, "MUJOCO_GL": os.environ["MUJOCO_GL"]}
    proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout
    video = _mediapy().read_video(out)
    assert video.shape == (4, 48, 64, 3) and video.dtype == np.uint8


def test_bad_frame_size_is_a_size_error_not_a_gl_one():
    model = swarm_mjx.make("coverage", n_agents=2).mj_model
    for height, width, message in (
        (32, 0, r"width must be an integer in \[1, 1280\].*got 0"),
        (-4, 32, r"height must be an integer in \[1, 1280\].*got -4"),
        (32, 2000, r"width must be an integer in \[1, 1280\].*got 2000"),
    ):
        with pytest.raises(ValueError, match=message):
            render.make_renderer(model, height, width)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--width", "0"], "--width must be an even number of pixels >= 2"),
        (["--height", "47"], "--height must be an even number of pixels >= 2"),
        (["--width", "2000"], r"--width must be an integer in \[1, 1280\]"),
        (["--steps", "0"], "--steps must be >= 1, got 0"),
        (["--num-envs", "0"], "--num-envs must be >= 1, got 0"),
        (["--policy", "sampled"], "--policy applies to a trained policy: pass --checkpoint"),
    ],
)
def test_cli_checks_sizes_before_rendering(capsys, flags, message):
    with pytest.raises(SystemExit) as info:
        render.main(["--scene", "coverage", "--n-agents", "2", *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert "OSMesa" not in err and "MUJOCO_GL" not in err


def test_cli_checkpoint_of_missing_run(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        render.main(["--scene", "coverage", "--n-agents", "2", "--checkpoint", str(tmp_path / "nope")])
    assert info.value.code == 2
    assert "config.json not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        render.main(["--num-envs", "2", "--env-index", "2"])
