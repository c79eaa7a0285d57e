"""The training CLI end to end (smoke preset, in a subprocess), resume, and rendering its checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"), "PYTHONPATH": str(ROOT)}


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "soccer"
    proc = _run("train/ppo_mjx.py", "--preset", "smoke", "--scene", "soccer", "--out", str(out))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return out, proc.stdout


def test_smoke_run_writes_every_file(smoke_run):
    out, stdout = smoke_run
    for name in ("config.json", "metrics.jsonl", "learning_curve.png", "attention.png", "eval.json", "rollout.mp4"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert any((out / "tb").iterdir())
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2]
    assert {"reward_per_step", "loss/entropy", "attention_sparsity", "env_steps", "wall_time"} <= set(rows[0])
    ev = json.loads((out / "eval.json").read_text())
    assert ev["goal_red"] + ev["goal_blue"] + ev["draw"] == pytest.approx(1.0)
    assert "env steps/s" in stdout and "ETA" in stdout


def test_resume_extends_the_run(smoke_run, tmp_path):
    out, _ = smoke_run
    proc = _run("train/ppo_mjx.py", "--resume", str(out), "--total-steps", "96", "--no-video")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resumed" in proc.stdout
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [1, 2, 3]


def test_render_a_trained_checkpoint(smoke_run, tmp_path):
    out, _ = smoke_run
    video = tmp_path / "policy.mp4"
    proc = _run(
        "-m",
        "swarm_mjx.render",
        "--checkpoint",
        str(out),
        "--steps",
        "4",
        "--width",
        "64",
        "--height",
        "64",
        "--out",
        str(video),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    import mediapy

    from swarm_mjx import render

    render._set_ffmpeg()  # the pinned ffmpeg, as render uses: mediapy's default is the PATH's
    assert mediapy.read_video(str(video)).shape == (4, 64, 64, 3)


def test_existing_run_folder_is_not_overwritten(smoke_run):
    out, _ = smoke_run
    proc = _run("train/ppo_mjx.py", "--preset", "smoke", "--scene", "soccer", "--out", str(out))
    assert proc.returncode != 0 and "--resume" in proc.stderr


def test_crossplay_table(smoke_run, tmp_path):
    out, _ = smoke_run
    proc = _run(
        "train/crossplay.py", str(out), str(out), "--names", "a", "b", "--episodes", "3", "--out", str(tmp_path / "cp")
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "cp.json").read_text())
    for red in ("a", "b"):
        for blue in ("a", "b"):
            assert sum(result["table"][red][blue]) == 3
    assert "| red \\ blue |" in (tmp_path / "cp.md").read_text()
