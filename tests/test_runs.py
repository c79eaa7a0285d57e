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


def test_portable_checkpoint_round_trip(tmp_path):
    tree = {"a": jnp.arange(3.0), "env": None, "key": jnp.asarray([1, 2], jnp.uint32), "n": jnp.int32(7)}
    path = tmp_path / runs.PORTABLE
    runs.save_portable(path, tree, {"update": 7, "episodes": np.array([3.0])})
    template = {"a": np.zeros(3, np.float32), "env": None, "key": np.zeros(2, np.uint32), "n": np.int32(0)}
    back, meta = runs.load_portable(path, template)
    assert meta == {"update": 7, "episodes": [3.0]} and back["env"] is None
    for k in ("a", "key", "n"):
        np.testing.assert_array_equal(back[k], tree[k])
        assert back[k].dtype == np.asarray(tree[k]).dtype
    assert [p.name for p in tmp_path.iterdir()] == [runs.PORTABLE]  # the temporary file was renamed
    with pytest.raises(ValueError, match=r"\['a'\] is float32\[3\], expected float32\[5\]"):
        runs.load_portable(path, {**template, "a": np.zeros(5, np.float32)})


def test_portable_checkpoint_of_the_gpu_soccer_run_is_a_few_mb():
    import dataclasses

    import jax

    from swarm_mjx import config, restore

    cfg = config.preset("ppo", "gpu")
    cfg = dataclasses.replace(cfg, env=config.EnvSpec("soccer", 20), run=dataclasses.replace(cfg.run, num_seeds=3))
    _, learner = restore.build(cfg)
    state = jax.eval_shape(jax.vmap(learner.init), jax.random.split(jax.random.PRNGKey(0), 3))
    portable = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(learner.portable(state)))
    full = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(learner.checkpointable(state)))
    # About 4 MB a seed (331k parameters and Adam's two moments, float32): 3 seeds fit one 16 MiB bundle,
    # while the env state of 2048 envs x 3 seeds is far past what a lease returns.
    assert portable / 3 < 5 * 2**20 and portable < 16 * 2**20 < full
