"""The wheel: a non-editable install, run from another folder, builds every scene from its package data."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Without PYTHONPATH: the source tree must not stand in for the installed package.
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

CHECK = """
import pathlib, sys
import swarm_mjx
from swarm_mjx.scenes import compose
venv = pathlib.Path(sys.prefix)
assert venv in pathlib.Path(swarm_mjx.__file__).parents, swarm_mjx.__file__
assert venv in pathlib.Path(str(compose.ASSETS / "agent.xml")).parents, compose.ASSETS
for scene in swarm_mjx.SCENES:
    env = swarm_mjx.make(scene)
    print(scene, env.n_agents, env.mj_model.nbody)
from swarm_mjx import pretrained
assert venv in pretrained.folder().parents, pretrained.folder()
print("policies", *pretrained.names())
"""


def _run(*cmd, cwd):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{cmd}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


def test_wheel_builds_every_scene_from_another_folder(tmp_path):
    # Built from a copy of the sources: setuptools writes build/ and *.egg-info beside them.
    src = tmp_path / "src"
    for folder in ("swarm_mjx", "assets"):
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__"))
    for file in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / file, src / file)
    _run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", tmp_path / "dist", src, cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("swarm_mjx-*.whl")
    # The dependencies come from this interpreter's site-packages; the package itself only from the wheel.
    _run(sys.executable, "-m", "venv", "--system-site-packages", tmp_path / "venv", cwd=tmp_path)
    python = tmp_path / "venv" / "bin" / "python"
    _run(python, "-m", "pip", "install", "-q", "--no-deps", wheel, cwd=tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = _run(python, "-c", CHECK, cwd=elsewhere)
    import swarm_mjx

    built = [line.split()[0] for line in out.splitlines() if line.split() and line.split()[0] in swarm_mjx.SCENES]
    assert built == list(swarm_mjx.SCENES), out
    from swarm_mjx import pretrained

    (shipped,) = [line.split()[1:] for line in out.splitlines() if line.startswith("policies")]
    assert shipped == pretrained.names(), out  # the shipped policies are package data too
