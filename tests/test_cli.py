"""The training CLI end to end (smoke preset, in a subprocess), resume, and rendering its checkpoint; what the
driver refuses (conflicting resume flags, a stale folder, bad sizes) before it writes anything."""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import subprocess_env

from swarm_mjx import config, driver, restore, runs

ROOT = Path(__file__).resolve().parents[1]
ENV = subprocess_env()


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout)


# The smoke run's flags. The other runs here add only flags that leave its compiled programs as they are
# (--total-steps, --no-video, --out), so that they load them from the persistent compilation cache: the
# suite's time is mostly compiling.
SMOKE = ("--preset", "smoke", "--scene", "soccer", "--updates-per-call", "2")
STRAIGHT = 12  # the smoke run's updates (32 env steps each)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "soccer"
    # 12 updates in calls of 2: the straight run of the kill-and-resume test. A resume to 13 must shorten its
    # call rather than run to 14.
    proc = _run("train/ppo_mjx.py", *SMOKE, "--total-steps", str(32 * STRAIGHT), "--out", str(out))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return out, proc.stdout


def test_smoke_run_writes_every_file(smoke_run):
    out, stdout = smoke_run
    for name in (
        "config.json",
        "metrics.jsonl",
        "learning_curve.png",
        "attention.png",
        "attention_heads.png",
        "eval.json",
        "rollout.mp4",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert any((out / "tb").iterdir())
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, STRAIGHT + 1))
    assert {"reward_per_step", "loss/entropy", "attention_sparsity", "env_steps", "wall_time"} <= set(rows[0])
    # The jitted calls' time is a part of the wall clock; the rest is what the loop does between them.
    spent = np.cumsum([r["update_time"] for r in rows])
    assert all(r["update_time"] > 0 for r in rows) and all(spent <= [r["wall_time"] + 1e-3 for r in rows])
    # Compiling (tracing and lowering at least, on a persistent-cache hit) counted from the run's start, growing.
    compiled = [r["compile_time"] for r in rows]
    assert compiled[0] > 0 and compiled == sorted(compiled)
    ev = json.loads((out / "eval.json").read_text())
    assert ev["goal_red"] + ev["goal_blue"] + ev["draw"] == pytest.approx(1.0)
    assert "env steps/s" in stdout and "ETA" in stdout


def test_resume_extends_the_run(smoke_run, tmp_path):
    out, _ = smoke_run
    n = STRAIGHT + 1
    proc = _run("train/ppo_mjx.py", "--resume", str(out), "--total-steps", str(32 * n), "--no-video")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resumed" in proc.stdout
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, n + 1))
    assert f"{n}/{n} updates" in proc.stdout and f"{n + 1}/{n}" not in proc.stdout
    assert config.read(out / "config.json").learner.total_steps == 32 * n


def test_resume_refuses_flags_that_change_the_run(smoke_run, capsys):
    out, _ = smoke_run
    before = (out / "config.json").read_text()
    assert driver.main("ppo", ["--resume", str(out), "--num-envs", "8", "--attention", "dense"]) == 2
    err = capsys.readouterr().err
    assert "--num-envs (the run has 4)" in err and "--attention (the run has 'sparse')" in err
    assert "--total-steps" in err  # what may change
    assert (out / "config.json").read_text() == before


def test_resume_may_change_how_the_normaliser_runs_not_the_network():
    """``--normaliser-kernel`` and ``--entity-kernel`` are speed only (the same network): a resumed run may change
    them, not ``--hidden``."""
    saved = config.preset("ppo", "smoke")
    for kernel in ("normaliser_kernel", "entity_kernel"):
        asked = dataclasses.replace(saved, network=dataclasses.replace(saved.network, **{kernel: "pallas"}))
        assert driver.resumed_config(saved, asked) is asked
    wider = dataclasses.replace(saved, network=dataclasses.replace(saved.network, hidden=64))
    with pytest.raises(ValueError, match=r"--hidden \(the run has 32\)"):
        driver.resumed_config(saved, wider)


def test_new_run_refuses_a_folder_with_metrics_but_no_checkpoint(tmp_path, capsys):
    out = tmp_path / "stale"
    out.mkdir()
    (out / "metrics.jsonl").write_text('{"update": 1}\n')
    assert driver.main("ppo", ["--preset", "smoke", "--out", str(out)]) == 2
    assert "metrics.jsonl of a run that saved no checkpoint" in capsys.readouterr().err
    assert (out / "metrics.jsonl").read_text() == '{"update": 1}\n' and not (out / "config.json").exists()
    assert driver.main("ppo", ["--resume", str(out)]) == 2  # no config.json: not a run folder
    assert "not found" in capsys.readouterr().err


@pytest.mark.parametrize(
    "flags, field",
    [
        (["--num-envs", "0"], "num_envs"),
        (["--num-envs", "-4"], "num_envs"),
        (["--num-steps", "0"], "num_steps"),
        (["--num-minibatches", "0"], "num_minibatches"),
        (["--update-epochs", "0"], "update_epochs"),
        (["--n-agents", "0"], "n_agents"),
        (["--n-agents", "3"], "even n_agents"),  # soccer: two equal teams
        (["--hidden", "0"], "hidden"),
        (["--num-seeds", "0"], "num_seeds"),
    ],
)
def test_sizes_are_validated_before_anything_is_written(tmp_path, capsys, flags, field):
    out = tmp_path / "run"
    assert driver.main("ppo", ["--preset", "smoke", "--out", str(out), *flags]) == 2
    assert field in capsys.readouterr().err
    assert not out.exists()


def _state(run_dir: Path, step: int | None = None):
    """(state, step) of the newest checkpoint, or of ``step``."""
    cfg = config.read(run_dir / "config.json")
    _, learner = restore.build(cfg)
    template = restore.template(learner, cfg.run.num_seeds)
    with runs.Checkpoints(run_dir) as ckpt:
        return ckpt.restore_newest(template) if step is None else (ckpt.restore(template, step), step)


def test_killed_and_resumed_run_equals_a_straight_run(smoke_run, tmp_path):
    # The straight run is the smoke run (its update 12 is kept even once test_resume_extends_the_run has
    # added a 13th); this one has its flags, in calls of 2, so the signal lands mid-way.
    straight, _ = smoke_run
    killed = tmp_path / "killed"
    cmd = [sys.executable, "train/ppo_mjx.py", *SMOKE, "--total-steps", str(32 * STRAIGHT), "--no-video"]
    proc = subprocess.Popen([*cmd, "--out", str(killed)], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    for line in proc.stdout:  # the first progress line: training has started
        if "updates" in line:
            proc.send_signal(signal.SIGTERM)
            break
    stdout, _ = proc.communicate(timeout=600)
    assert proc.returncode == 128 + signal.SIGTERM, stdout[-2000:]
    assert "stopped at update" in stdout and f"/{STRAIGHT}" in stdout and f"{STRAIGHT}/{STRAIGHT}" not in stdout

    resumed = _run("train/ppo_mjx.py", "--resume", str(killed))
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    (a, step_a), (b, step_b) = _state(straight, STRAIGHT), _state(killed)
    assert step_a == step_b == STRAIGHT
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    rows = runs.read_metrics(killed)
    assert [r["update"] for r in rows] == list(range(1, STRAIGHT + 1))


def test_render_a_trained_checkpoint(smoke_run, tmp_path):
    out, _ = smoke_run
    video = tmp_path / "policy.mp4"
    proc = _run(
        "-m",
        "swarm_mjx.render",
        "--checkpoint",
        str(out),
        "--policy",
        "sampled",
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
    assert "Event loop is closed" not in proc.stderr  # the checkpoint manager was closed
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


def _adam_count(tree) -> int:
    leaves = jax.tree_util.tree_flatten_with_path(tree.opt_state)[0]
    (count,) = [x for p, x in leaves if jax.tree_util.keystr(p).endswith(".count")]
    return int(np.asarray(count).ravel()[0])


def test_resume_from_the_portable_checkpoint_alone(smoke_run, tmp_path):
    first, _ = smoke_run  # at update 12, or 13 once test_resume_extends_the_run has run
    cfg = config.read(first / "config.json")
    _, learner = restore.build(cfg)
    template = learner.portable(restore.template(learner, 1))
    exact, step = _state(first)
    saved, meta = runs.load_portable(first / runs.PORTABLE, template)
    assert step == meta["update"] and meta["env_steps"] == 32 * step
    for x, y in zip(jax.tree.leaves(learner.portable(exact)), jax.tree.leaves(saved), strict=True):
        np.testing.assert_array_equal(x, y)  # params, optimiser state, key, counters: as the exact checkpoint
    assert (first / runs.PORTABLE).stat().st_size < 2**20

    fresh = tmp_path / "fresh"  # what comes back from a lease: the portable checkpoint and the config
    fresh.mkdir()
    for name in (runs.PORTABLE, "config.json"):
        (fresh / name).write_bytes((first / name).read_bytes())
    total = 32 * (step + 1)
    # A subprocess, as test_resume_extends_the_run: the same flags, so the same programs from the cache.
    proc = _run("train/ppo_mjx.py", "--resume", str(fresh), "--total-steps", str(total), "--no-video")
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert f"at update {step} from its portable checkpoint" in out
    assert "fresh: env_state (new episodes, staggered)" in out
    after, meta = runs.load_portable(fresh / runs.PORTABLE, template)
    assert meta["update"] == step + 1 and meta["env_steps"] == total and int(after.update[0]) == step + 1
    assert _adam_count(after) == _adam_count(saved) + cfg.learner.update_epochs * cfg.learner.num_minibatches
    assert [r["update"] for r in runs.read_metrics(fresh)] == [step + 1]


def test_a_run_without_exact_checkpoints_saves_the_portable_one_and_a_resume_takes_the_newer(smoke_run, tmp_path):
    """``--no-exact-checkpoint`` (what a campaign's runs train with) saves the portable checkpoint alone; a later
    resume with exact checkpoints on passes over the folder's older exact one instead of rolling the run back."""
    run = tmp_path / "run"
    shutil.copytree(smoke_run[0], run)
    with runs.Checkpoints(run) as ckpt:
        step = ckpt.latest()
    proc = _run(
        "train/ppo_mjx.py", "--resume", str(run), "--total-steps", str(32 * (step + 1)), "--no-video",
        "--no-exact-checkpoint",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"at update {step} from its portable checkpoint" in proc.stdout  # not from the exact one, though here
    with runs.Checkpoints(run) as ckpt:
        assert ckpt.latest() == step  # nothing new saved exactly
    assert runs.portable_meta(run / runs.PORTABLE)["update"] == step + 1
    rows = runs.read_rows(run / "eval.jsonl")
    assert rows and all(r["eval_time"] > 0 for r in rows)

    cfg = config.read(run / "config.json")
    assert not cfg.run.exact_checkpoint
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, exact_checkpoint=True))
    _, learner = restore.build(cfg)
    init = driver.init_seeds(learner.init)
    state = init(jax.random.split(jax.random.PRNGKey(0), cfg.run.num_seeds))
    state, done, said = driver._restore(run, cfg, learner, init, state)
    assert done == step + 1 and "from its portable checkpoint" in said
    assert int(np.asarray(state.update).ravel()[0]) == step + 1


def test_a_resume_passes_over_an_older_exact_checkpoint_where_the_newest_is_damaged(smoke_run, tmp_path, capsys):
    """The newest exact checkpoint unreadable, the one before it readable, ``portable.npz`` of the newest update: the
    resume takes the portable one (fresh episodes) rather than rolling the run back an update."""
    run = tmp_path / "run"
    shutil.copytree(smoke_run[0], run)
    with runs.Checkpoints(run) as ckpt:
        older, newest = ckpt.steps()[-2:]
    assert runs.portable_meta(run / runs.PORTABLE)["update"] == newest
    for path in (run / "checkpoints" / str(newest)).rglob("*"):
        if path.is_file():
            path.write_bytes(b"garbage")
    cfg = config.read(run / "config.json")
    assert cfg.run.exact_checkpoint
    _, learner = restore.build(cfg)
    init = driver.init_seeds(learner.init)
    state = init(jax.random.split(jax.random.PRNGKey(0), cfg.run.num_seeds))
    state, done, said = driver._restore(run, cfg, learner, init, state)
    assert done == newest and "from its portable checkpoint" in said
    assert int(np.asarray(state.update).ravel()[0]) == newest
    out = capsys.readouterr().out
    assert f"checkpoint {newest} is unreadable" in out
    assert f"the newest readable exact checkpoint, {older}, is older than {runs.PORTABLE}" in out


def test_a_resume_whose_exact_checkpoints_all_fail_names_the_portable_way_on(smoke_run, tmp_path):
    """No exact checkpoint restores (damaged here; on 2026-12-25 one written before the scenes' ``in_place``
    metric no longer matched the env state), ``portable.npz`` of the same update: the error says how to resume
    from it (``--no-exact-checkpoint``) rather than leaving the run stuck."""
    run = tmp_path / "run"
    shutil.copytree(smoke_run[0], run)
    for path in (run / "checkpoints").rglob("*"):
        if path.is_file() and path.name != "metadata":
            path.write_bytes(b"garbage")
    cfg = config.read(run / "config.json")
    _, learner = restore.build(cfg)
    init = driver.init_seeds(learner.init)
    state = init(jax.random.split(jax.random.PRNGKey(0), cfg.run.num_seeds))
    with pytest.raises(ValueError, match=r"also holds portable\.npz \(update \d+\): resume from it with --no-exact"):
        driver._restore(run, cfg, learner, init, state)


def test_init_from_starts_a_larger_team_from_a_runs_parameters(smoke_run, tmp_path):
    source, _ = smoke_run  # soccer 2 v 2
    saved = config.read(source / "config.json")
    cfg = dataclasses.replace(
        saved,
        env=dataclasses.replace(saved.env, n_agents=6),  # 3 v 3: the network does not depend on n
        run=dataclasses.replace(saved.run, out=tmp_path / "b", init_from=source, num_seeds=2),
    )
    assert config.from_dict(config.to_dict(cfg)) == cfg
    _, learner = restore.build(cfg)
    init = driver.init_seeds(learner.init)
    fresh = init(jax.random.split(jax.random.PRNGKey(1), 2))
    state, said = driver.warm_start(cfg, learner, fresh)
    assert f"initialised from the parameters of {source / runs.PORTABLE} (soccer, 4 agents" in said
    src, _ = runs.load_portable(source / runs.PORTABLE, learner.portable(restore.template(learner, 1)))
    for got, want in zip(jax.tree.leaves(state.params), jax.tree.leaves(src.params), strict=True):
        for seed in range(2):  # the source's one seed, for each of this run's seeds
            np.testing.assert_array_equal(got[seed], want[0])
    for name in ("opt_state", "env_state", "key", "update"):  # the rest stays as init made it
        for got, want in zip(jax.tree.leaves(getattr(state, name)), jax.tree.leaves(getattr(fresh, name)), strict=True):
            np.testing.assert_array_equal(got, want)
    assert _adam_count(state) == 0

    wider = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden=2 * cfg.network.hidden))
    with pytest.raises(ValueError, match=f"was trained with --hidden {cfg.network.hidden!r}"):
        driver.warm_start(wider, learner, fresh)
    # Finer pushes reshape the policy head: the flag is named. The JSON's list reads back as the tuple.
    finer = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, push_levels=[1.0, 0.25]))
    assert finer.env.push_levels == (1.0, 0.25) and config.from_dict(config.to_dict(finer)) == finer
    with pytest.raises(ValueError, match=r"was trained with --push-levels None \(this run: \(1.0, 0.25\)\)"):
        driver.warm_start(finer, learner, fresh)
    _, wide = restore.build(wider)  # shapes that do not fit either: the flag is named, not an array
    with pytest.raises(ValueError, match=f"was trained with --hidden {cfg.network.hidden!r}"):
        driver.warm_start(wider, wide, driver.init_seeds(wide.init)(jax.random.split(jax.random.PRNGKey(1), 2)))
    empty = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, init_from=tmp_path))
    with pytest.raises(FileNotFoundError, match="expected a run folder holding portable.npz or params.npz"):
        driver.warm_start(empty, learner, fresh)


def test_init_from_a_file_of_parameters_only_checks_their_shapes(smoke_run, tmp_path):
    source, _ = smoke_run
    cfg = config.read(source / "config.json")
    _, learner = restore.build(cfg)
    src, meta = runs.load_portable(source / runs.PORTABLE, learner.portable(restore.template(learner, 1)))
    cut = tmp_path / "policy.npz"  # a shipped policy: no config.json beside it, none in its meta
    runs.save_portable(cut, runs.ParamsOnly(src.params), {"env_steps": meta["env_steps"]})
    assert cut.stat().st_size < (source / runs.PORTABLE).stat().st_size
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, init_from=cut))
    fresh = driver.init_seeds(learner.init)(jax.random.split(jax.random.PRNGKey(1), 1))
    state, _ = driver.warm_start(cfg, learner, fresh)
    for got, want in zip(jax.tree.leaves(state.params), jax.tree.leaves(src.params), strict=True):
        np.testing.assert_array_equal(got, want)
    # A run folder holding its parameters alone (a finished campaign run's params.npz, its checkpoint left
    # behind): read from there, its config.json beside it checked.
    folder = tmp_path / "finished"
    folder.mkdir()
    runs.save_params_only(source / runs.PORTABLE, folder / runs.PARAMS)
    (folder / "config.json").write_bytes((source / "config.json").read_bytes())
    from_folder = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, init_from=folder))
    state, said = driver.warm_start(from_folder, learner, fresh)
    assert f"initialised from the parameters of {folder / runs.PARAMS}" in said
    for got, want in zip(jax.tree.leaves(state.params), jax.tree.leaves(src.params), strict=True):
        np.testing.assert_array_equal(got, want)
    wider = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden=2 * cfg.network.hidden))
    _, other = restore.build(wider)
    with pytest.raises(ValueError, match="does not fit this run's network"):
        driver.warm_start(wider, other, driver.init_seeds(other.init)(jax.random.split(jax.random.PRNGKey(1), 1)))


def test_shipped_policy_round_trip_films_and_starts_a_run(smoke_run, tmp_path, monkeypatch):
    from swarm_mjx import pretrained, render

    source, _ = smoke_run
    monkeypatch.setattr(pretrained, "folder", lambda: tmp_path / "policies")  # not the package's own folder
    file = pretrained.ship(source, "tiny", "the smoke run, for this test")
    assert pretrained.names() == ["tiny"] and file.stat().st_size < 2**20
    assert "tiny: soccer, 4 agents" in pretrained.describe("tiny")
    env, network, params, cfg = pretrained.load("tiny", n_agents=6)  # another size: the network does not mind
    assert env.n_agents == 6 and cfg.env.n_agents == 6
    want = restore.load_run(source)[2]
    for got, ref in zip(jax.tree.leaves(params), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(got, ref)
    with pytest.raises(ValueError, match="no shipped policy 'nope'; shipped: tiny"):
        pretrained.path("nope")

    video = tmp_path / "tiny.mp4"
    render.main(["--pretrained", "tiny", "--n-agents", "6", "--steps", "3", "--width", "64", "--height", "64",
                 "--policy", "sampled", "--out", str(video)])  # fmt: skip
    assert video.stat().st_size > 0

    saved = config.read(source / "config.json")
    cfg = dataclasses.replace(saved, run=dataclasses.replace(saved.run, init_from=Path("pretrained:tiny")))
    _, learner = restore.build(cfg)
    fresh = driver.init_seeds(learner.init)(jax.random.split(jax.random.PRNGKey(1), 1))
    state, said = driver.warm_start(cfg, learner, fresh)
    assert f"initialised from the parameters of {file} (soccer, 4 agents" in said
    for got, ref in zip(jax.tree.leaves(state.params), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(got[0], ref)


def test_the_shipped_policies_load_and_are_small():
    from swarm_mjx import pretrained

    for name in pretrained.names():
        meta = pretrained.info(name)
        assert meta["note"] and pretrained.path(name).stat().st_size <= 2 * 2**20, name
        env, network, params, cfg = pretrained.load(name)
        assert env.name == cfg.env.scene and all(np.isfinite(x).all() for x in jax.tree.leaves(params))
    # A scene's name (``--pretrained soccer``, ``pretrained:soccer``) picks a shipped policy of that scene.
    for scene, name in pretrained.BY_SCENE.items():
        assert name in pretrained.names() and pretrained.path(scene) == pretrained.path(name), scene
        assert config.from_dict(pretrained.info(scene)["config"]).env.scene == scene
