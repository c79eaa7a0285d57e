"""Run folders: the newest readable checkpoint is restored past damaged or empty ones, and says so."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from swarm_mjx import runs

TREE = {"a": jnp.arange(3.0), "b": {"c": jnp.ones((2, 2))}}


def _saved(tmp_path, steps=(1, 2)):
    with runs.Checkpoints(tmp_path) as ckpt:
        for step in steps:
            ckpt.save(step, {"a": TREE["a"] + step, "b": TREE["b"]})
    return tmp_path / "checkpoints"


def test_damaged_latest_checkpoint_falls_back_to_the_older_one(tmp_path, capsys):
    folder = _saved(tmp_path)
    for path in (folder / "2").rglob("*"):
        if path.is_file():
            path.write_bytes(b"garbage")
    with runs.Checkpoints(tmp_path) as ckpt:
        tree, step = ckpt.restore_newest(TREE)
        assert step == 1 and ckpt.steps() == [1]
        ckpt.save(2, tree)  # the moved-aside step can be saved again
    np.testing.assert_array_equal(tree["a"], TREE["a"] + 1)
    out = capsys.readouterr().out
    assert "checkpoint 2 is unreadable" in out and "newest readable checkpoint, 1" in out
    assert (folder / "2.unreadable").is_dir()


def test_empty_checkpoint_folder_is_named_empty_not_a_mismatch(tmp_path, capsys):
    folder = _saved(tmp_path)
    for path in sorted((folder / "2").rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    with runs.Checkpoints(tmp_path) as ckpt:
        with pytest.raises(ValueError, match=r"checkpoints/2 is empty"):
            ckpt.restore(TREE, 2)
        _, step = ckpt.restore_newest(TREE)
    assert step == 1
    out = capsys.readouterr().out
    assert "is empty" in out and "does not match" not in out


def test_no_readable_checkpoint_lists_each_failure(tmp_path):
    _saved(tmp_path, steps=(1,))
    other = {"a": jnp.arange(5.0), "b": {"c": jnp.ones((2, 2))}}  # another run's shapes
    with (
        runs.Checkpoints(tmp_path) as ckpt,
        pytest.raises(ValueError, match=r"no checkpoint .* restores.*1 does not match"),
    ):
        ckpt.restore_newest(other)
    with runs.Checkpoints(tmp_path / "none") as ckpt, pytest.raises(FileNotFoundError, match="no checkpoint"):
        ckpt.restore_newest(TREE)
