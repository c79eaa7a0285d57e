"""Run folders: the newest readable checkpoint is restored past damaged or empty ones, and says so; the
attention figures draw what evaluation recorded."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import swarm_mjx
from swarm_mjx import evaluate, runs
from swarm_mjx.nn import make_network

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


def test_attention_heads_figure_draws_each_head_not_the_mean(tmp_path):
    """The per-head figure: one panel per hop x (relation, head), each the episode-mean weights of that
    head, agents in the scene's grouping; the mean heatmap's graph is their last hop's head mean."""
    env = swarm_mjx.make("soccer", n_agents=4, episode_length=6)
    net = make_network("sparse", env.num_actions, multi_relational=True, hidden=16, qkv_dim=16)
    params = net.init(jax.random.PRNGKey(0), jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    ev = evaluate.evaluate(env, net, params, jax.random.PRNGKey(1), 2)
    heads = ev["head_attention"]
    assert heads.shape == (2, 2, 4, 4, 4)  # [L, R, H, N, N]
    np.testing.assert_allclose(heads[-1].mean(1).sum(0), ev["attention"], atol=1e-5)
    order, bounds = env.agent_groups(ev["final"])
    path = tmp_path / "heads.png"
    panels = runs.plot_attention_heads(heads, order, bounds, path, "test")
    assert path.stat().st_size > 0 and panels.shape == (2, 8, 4, 4)
    for hop, r, h in np.ndindex(2, 2, 4):
        np.testing.assert_array_equal(panels[hop, r * 4 + h], heads[hop, r, h][np.ix_(order, order)])
    mean = heads.mean(2)  # [L, R, N, N]: what the mean heatmap would show per relation
    assert any(not np.allclose(heads[1, r, h], mean[1, r]) for r, h in np.ndindex(2, 4))


def test_attention_heads_reorders_rows_and_columns(tmp_path):
    heads = np.arange(2 * 1 * 2 * 3 * 3, dtype=np.float32).reshape(2, 1, 2, 3, 3)
    order = np.array([2, 0, 1])
    panels = runs.plot_attention_heads(heads, order, [1], tmp_path / "h.png", "t")
    assert panels.shape == (2, 2, 3, 3)
    np.testing.assert_array_equal(panels[1, 1], heads[1, 0, 1][order][:, order])


def test_network_without_head_weights_evaluates_without_them():
    """MAAC's network returns only the graph: no per-head figure, the mean one as before."""
    from swarm_mjx.learners import maac

    env = swarm_mjx.make("coverage", n_agents=3, episode_length=4)
    net = maac.MAAC(num_actions=5, policy_hidden=16, critic_hidden=32)
    params = net.init(jax.random.PRNGKey(0), jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    ev = evaluate.evaluate(env, net, params, jax.random.PRNGKey(1), 2)
    assert ev["head_attention"] is None and ev["attention"].shape == (3, 3)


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
