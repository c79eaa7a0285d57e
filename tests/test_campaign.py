"""The campaign across leases: a budgeted call bundles what the next needs within a lease's limits, the
bundle unpacks into results/, a second call continues (not restarts) from there, and the report draws it."""

from __future__ import annotations

import importlib.util
import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from swarm_mjx import campaign, restore, runs

ROOT = Path(__file__).resolve().parents[1]
SHORT, LONG = "coverage-2-sparse", "coverage-3-sparse"
# Both sparse, as the curriculum test's coverage 2 -> 3 below: its programs are the ones these two runs compile,
# and the persistent compilation cache serves them (this file cold, 2-core CPU: compiling 172 s -> 141 s).
MANIFEST = {
    "defaults": {
        "preset": "smoke",
        "seeds": 1,  # one seed keeps it short (several: test_ppo.py::test_success_rate_coverage_2_over_three_seeds)
        "set": {
            "run.updates_per_call": 2,
            "run.eval_episodes": 2,
            "run.eval_interval": 8,
            "run.eval_interval_episodes": 2,
        },
    },
    "grid": [  # listed longest first: the campaign orders them smallest first
        {"scene": "coverage", "n_agents": 3, "attention": "sparse", "total_steps": 64_000},
        {"scene": "coverage", "n_agents": 2, "attention": "sparse", "total_steps": 64},
    ],
}


def _cli():
    spec = importlib.util.spec_from_file_location("campaign_cli", ROOT / "train" / "campaign.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def _check_bundles(folder: Path) -> list[Path]:
    """The files a lease would return: at most 8, each at most 16 MiB, no deeper than two folders."""
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    assert 1 <= len(files) <= 8 and all(p.parent == folder for p in files)
    for path in files:
        assert path.stat().st_size <= 16 * 2**20
        with tarfile.open(path) as tar:
            assert all(m.isfile() and len(Path(m.name).parts) <= 2 for m in tar.getmembers())
    return files


def _updates(results: Path, name: str) -> list[int]:
    return [r["update"] for r in runs.read_metrics(results / name)]


def test_manifest_order_names_and_errors(tmp_path):
    entries = campaign.expand(MANIFEST)
    assert [e.name for e in entries] == [SHORT, LONG]
    assert entries[1].cfg.run.num_seeds == 1 and not entries[1].cfg.run.video
    with pytest.raises(ValueError, match="no config field 'learner.num_env'"):
        campaign.expand({"grid": [{"scene": "coverage", "n_agents": 3, "set": {"learner.num_env": 4}}]})
    names = {
        e.name for f in ("campaign.json", "campaign-ladder.json") for e in campaign.load_manifest(ROOT / "train" / f)
    }
    assert {
        "coverage-30-sparsemax",
        "formation-20-dense",
        "soccer-20-sparse",
        "soccer-4-dense",
        "soccer-10-sparse-cur",
    } <= names
    # A tag names a variant the label does not: a learner setting; the report still files it under its size.
    tagged = {"scene": "coverage", "n_agents": 3, "attention": "sparse", "tag": "nlr0.1"}
    (entry,) = campaign.expand({"grid": [{**tagged, "set": {"learner.normaliser_lr_scale": 0.1}}]})
    assert entry.name == "coverage-3-sparse-nlr0.1" and entry.cfg.learner.normaliser_lr_scale == 0.1
    assert campaign._size_of(entry.name) == campaign._size_of("coverage-3-sparse-entity-dense-cur") == "coverage-3"
    with pytest.raises(ValueError, match="a tag is letters"):
        campaign.expand({"grid": [{**tagged, "tag": "a/b"}]})


def test_campaign_bundles_unpacks_continues_and_reports(tmp_path):
    main = _cli()
    manifest, results = tmp_path / "m.json", tmp_path / "results"
    manifest.write_text(json.dumps(MANIFEST))
    common = ["--manifest", str(manifest), "--results", str(results)]

    # Budgets of a second: a call trains the run it starts for one chunk at least, which is all the test needs.
    assert main(["--budget", "1", *common, "--bundle-out", str(tmp_path / "lease1")]) == 0
    assert main(["--unpack", *map(str, _check_bundles(tmp_path / "lease1")), "--results", str(results)]) == 0
    assert _updates(results, SHORT) == [1, 2] and (results / SHORT / "eval.json").is_file()  # finished
    for name in campaign.FILES:
        assert (results / SHORT / name).is_file(), name
    ev = runs.read_rows(results / SHORT / "eval.jsonl")
    assert ev[0]["update"] == 0 and {"env_steps", "episodes", "success_rate", "reward_per_step"} <= set(ev[0])
    assert len(ev[0]["success_rate"]) == 1  # a list per seed
    assert restore.load_run(results / SHORT)[3].env.n_agents == 2  # a results/ folder loads for cross-play, video
    # The first call had no time left to start the second run, so two more calls: the second must continue
    # the first's rows.
    seen = []
    for lease in ("lease2", "lease3"):
        assert main(["--budget", "1", *common, "--bundle-out", str(tmp_path / lease)]) == 0
        (bundle,) = _check_bundles(tmp_path / lease)
        with tarfile.open(bundle) as tar:
            assert not any(m.name.startswith(SHORT) for m in tar.getmembers())  # finished runs are not retrained
        assert main(["--unpack", str(bundle), "--results", str(results)]) == 0
        seen.append(_updates(results, LONG))
    first, second = seen
    assert 0 < len(first) < len(second) and second[: len(first)] == first  # continued, not restarted
    assert second == list(range(1, len(second) + 1))  # one row per update
    assert campaign.progress(results / LONG)["update"] == second[-1] < 2000
    assert len(runs.read_rows(results / campaign.CALLS)) == 3

    out = tmp_path / "report"
    assert main(["--report", "--results", str(results), "--report-out", str(out)]) == 0
    assert (out / "coverage-2.png").stat().st_size > 0 and (out / "coverage-3.png").stat().st_size > 0
    table = (out / "table.md").read_text()
    assert SHORT in table and LONG in table and "success_rate" in table


def test_curriculum_starts_each_size_from_the_one_before(tmp_path, capsys):
    manifest = {
        "defaults": {**MANIFEST["defaults"], "total_steps": 64},
        "grid": [{"scene": "coverage", "n_agents": [2, 3], "attention": "sparse", "curriculum": True}],
    }
    first, second = campaign.expand(manifest)
    assert (first.name, first.source) == ("coverage-2-sparse", None)
    assert (second.name, second.source) == ("coverage-3-sparse-cur", "coverage-2-sparse")
    results, work = tmp_path / "results", tmp_path / "work"
    # Its source unfinished (and not in this call), the second size waits: nothing to bundle.
    assert campaign.train([second], 300, results, tmp_path / "lease0") == []
    assert "coverage-3-sparse-cur: waits for coverage-2-sparse" in capsys.readouterr().out

    (bundle,) = campaign.train([first, second], 300, results, tmp_path / "lease1", work=work)
    out = capsys.readouterr().out
    assert f"initialised from the parameters of {work / first.name / runs.PORTABLE} (coverage, 2 agents" in out
    campaign.unpack(bundle, results)
    for entry in (first, second):
        assert campaign.finished(results / entry.name, entry), entry.name
    saved = campaign.config.read(results / second.name / "config.json")
    assert saved.run.init_from == work / first.name and saved.env.n_agents == 3
    # The report counts a curriculum's earlier sizes: its axes and table start at the first size's steps.
    before = campaign.progress(results / first.name)
    head = campaign.head_start(results, saved)
    assert (
        head == {"env_steps": before["env_steps"], "episodes": float(np.mean(before["episodes"]))}
        and head["env_steps"] > 0
    )
    assert campaign.head_start(results, campaign.config.read(results / first.name / "config.json")) == {
        "env_steps": 0.0,
        "episodes": 0.0,
    }
    campaign.report(results, tmp_path / "report")
    assert f"(+ {before['env_steps']:,} at earlier sizes)" in (tmp_path / "report" / "table.md").read_text()
    assert campaign.head_start(tmp_path / "elsewhere", saved) is None  # an earlier size not at hand: unknown
    with pytest.raises(ValueError, match="a curriculum needs a list of two or more n_agents"):
        campaign.expand({"grid": [{"scene": "coverage", "n_agents": 3, "curriculum": True}]})


def test_versus_report_scores_every_seed_of_each_soccer_run(tmp_path):
    """The report's soccer table: each seed's parameters against random and scripted play
    (``evaluate.versus_seeds``: every seed scored on its own, the reference games played once), mean and
    spread over seeds; runs of other scenes are left out."""
    import dataclasses

    import jax

    from swarm_mjx import config, evaluate

    results, name = tmp_path / "results", "soccer-4-sparse"
    cfg = config.preset("ppo", "smoke")
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, num_seeds=2))
    assert cfg.env.scene == "soccer"
    env, learner = restore.build(cfg)
    init = jax.jit(learner.init)
    state = jax.tree.map(lambda *x: np.stack(x), *(init(jax.random.PRNGKey(s)) for s in (3, 4)))  # seeds differ
    (results / name).mkdir(parents=True)
    config.write(results / name / "config.json", cfg)
    runs.save_portable(results / name / runs.PORTABLE, learner.portable(state), {"update": 1, "env_steps": 64})
    assert campaign.versus_report(tmp_path / "nothing", tmp_path / "out") == []  # no soccer run: no table

    json_path, md_path = campaign.versus_report(results, tmp_path / "out", episodes=3)
    (row,) = runs.read_json(json_path)["runs"]
    assert row["run"] == name and row["seeds"] == 2 and row["env_steps"] == 64
    reverse = jax.tree.map(lambda x: x[::-1], state.params)
    for opponent in evaluate.OPPONENTS:
        games, reference = evaluate.versus_seeds(env, learner.network, state.params, jax.random.PRNGKey(7), opponent, 3)
        assert len(games) == 2 and games[0]["reward_per_step"] != games[1]["reward_per_step"]  # seeds told apart
        # Each seed is scored on its own: the seeds reversed, their scores come back reversed, the reference
        # (which no seed plays in) unchanged.
        assert evaluate.versus_seeds(env, learner.network, reverse, jax.random.PRNGKey(7), opponent, 3) == (
            games[::-1],
            reference,
        )
        for k in campaign.VERSUS_KEYS:
            assert row[opponent][k]["mean"] == pytest.approx(np.mean([g[k] for g in games]))
            assert row[opponent][k]["std"] == pytest.approx(np.std([g[k] for g in games]))
            assert row[opponent]["reference"][k] == pytest.approx(reference[k])
        assert sum(reference[k] for k in ("win", "loss", "draw")) == pytest.approx(1.0)
    assert name in md_path.read_text()
    with pytest.raises(SystemExit):
        _cli()(["--status", "--versus", "3"])  # --versus belongs to --report
