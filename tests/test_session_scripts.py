"""The GPU call's shell scripts, run here with a stand-in for the campaign: the compiled programs a call
returns fit what a call may return, and never crowd out its bundles."""

from __future__ import annotations

import os
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIMIT = 16 * 2**20  # one file a call returns (the device's limit)

STAND_IN = """
import os, pathlib, sys
out = pathlib.Path(sys.argv[sys.argv.index("--bundle-out") + 1])
cache = pathlib.Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
(out / "seen.txt").write_text("\\n".join(sorted(p.name for p in cache.rglob("*") if p.is_file())))
for i in range(int(os.environ["BUNDLES"])):
    (out / f"bundle-x-{i + 1}of9.tar.gz").write_bytes(b"b" * int(os.environ["BUNDLE_BYTES"]))
(cache / "autotune").mkdir(exist_ok=True)
size = int(os.environ["PROGRAM_BYTES"])
for i in range(int(os.environ["PROGRAMS"])):  # many small files: tar's headers count
    (cache / ("autotune" if i % 2 else ".") / f"jit_p{i}-cache").write_bytes(os.urandom(size))
"""


def _call(tmp_path: Path, **env) -> tuple[subprocess.CompletedProcess, Path]:
    repo = tmp_path / "repo"
    (repo / "train").mkdir(parents=True)
    (repo / "bench" / "sessions").mkdir(parents=True)
    shutil.copy(ROOT / "bench" / "sessions" / "campaign.sh", repo / "bench" / "sessions")
    (repo / "train" / "campaign.py").write_text(STAND_IN)
    (repo / ".gpu-cache" / "autotune").mkdir(parents=True)
    (repo / ".gpu-cache" / "autotune" / "carried-cache").write_bytes(b"c")
    out = tmp_path / "out"
    out.mkdir()
    run_env = {
        **os.environ,
        "OUT": str(out),
        "BUDGET": "1",
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache"),
        **{k: str(v) for k, v in env.items()},
    }
    proc = subprocess.run(
        ["bash", "bench/sessions/campaign.sh"], cwd=repo, env=run_env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc, out


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_a_call_returns_its_new_programs_in_one_file_under_the_limit(tmp_path):
    # 3,000 files of 5 kB: 14.6 MiB of data, past 16 MiB with tar's 512-byte headers and padding if all went
    _, out = _call(tmp_path, BUNDLES=2, BUNDLE_BYTES=1000, PROGRAMS=3000, PROGRAM_BYTES=5000)
    assert "carried-cache" in (out / "seen.txt").read_text()  # the carried programs seeded the cache
    (cache,) = out.glob("jax-cache-*.tar")
    assert cache.stat().st_size <= LIMIT
    with tarfile.open(cache) as tar:
        names = tar.getnames()
    assert names and "autotune/carried-cache" not in names  # only what this call compiled
    assert any(n.startswith("autotune/") for n in names) and len(names) < 3000
    assert len(list(out.glob("bundle-*"))) == 2


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_the_bundles_come_first(tmp_path):
    # 7 bundles and seen.txt: 8 files, the most a call returns, so no cache file
    proc, out = _call(tmp_path, BUNDLES=7, BUNDLE_BYTES=1000, PROGRAMS=4, PROGRAM_BYTES=100)
    assert not list(out.glob("jax-cache-*")), proc.stdout
    # 6 bundles of 9 MiB: 54 MiB of the 64 a call returns together, so a cache file of at most about 8 MiB
    _, out = _call(tmp_path / "b", BUNDLES=6, BUNDLE_BYTES=9 * 2**20, PROGRAMS=400, PROGRAM_BYTES=50_000)
    assert len(list(out.glob("jax-cache-*.tar"))) == 1
    assert sum(p.stat().st_size for p in out.iterdir()) <= 64 * 2**20


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_gpu_cache_add_keeps_the_newest_under_its_cap(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for i in range(6):  # 1 MiB each, older to newer
        f = src / f"p{i}-cache"
        f.write_bytes(b"x" * 2**20)
        os.utime(f, (1_000_000 + i, 1_000_000 + i))
    with tarfile.open(tmp_path / "c.tar", "w") as tar:
        for f in sorted(src.iterdir()):
            tar.add(f, arcname=f.name)
    repo = tmp_path / "repo"
    repo.mkdir()
    proc = subprocess.run(
        ["bash", str(ROOT / "bench" / "sessions" / "gpu-cache.sh"), "add", str(tmp_path / "c.tar")],
        cwd=repo,
        env={**os.environ, "CAP_MIB": "3"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (repo / ".gpu-cache").iterdir()) == ["p3-cache", "p4-cache", "p5-cache"]
