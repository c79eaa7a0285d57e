"""The campaign across leases: a budgeted call bundles what the next needs within a lease's limits, the
bundle unpacks into results/, a second call continues (not restarts) from there, and the report draws it."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pytest
from conftest import subprocess_env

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


def test_the_cli_exits_with_its_status_past_a_thread_still_compiling_ahead():
    """A call whose budget ends while the next run compiles ahead exits at once with its status (the interpreter's
    teardown under XLA's compiling thread aborted an H200 call, status 134, after its bundles were written)."""
    script = "\n".join(
        [
            "import importlib.util, threading, time",
            f"spec = importlib.util.spec_from_file_location('cli', {str(ROOT / 'train' / 'campaign.py')!r})",
            "cli = importlib.util.module_from_spec(spec)",
            "spec.loader.exec_module(cli)",
            "name = cli.campaign.AHEAD_THREAD + 'coverage-3-sparse'",
            "threading.Thread(target=time.sleep, args=(600,), name=name, daemon=True).start()",
            "assert [t.name for t in cli.campaign.compiling_ahead()] == [name]",
            "print('bundled', end='')",  # unflushed: finish flushes it
            "cli.finish(3)",
        ]
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=subprocess_env()
    )
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert proc.stdout.endswith("bundled")
    assert campaign.compiling_ahead() == []  # none here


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
    assert not entries[1].cfg.run.exact_checkpoint  # a call returns the portable checkpoints only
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
    # ... and its figure's line keeps the tag: "sparse" alone named two of coverage-10's curricula alike
    _, cur = campaign.expand({"grid": [{**tagged, "n_agents": [3, 5], "curriculum": True}]})
    assert campaign._line_label(entry.name, entry.cfg, None) == "sparse-nlr0.1"
    assert campaign._line_label(cur.name, cur.cfg, None) == "sparse-nlr0.1-cur"
    with pytest.raises(ValueError, match="a tag is letters"):
        campaign.expand({"grid": [{**tagged, "tag": "a/b"}]})
    # An env setting through ``set``: the JSON's list arrives as EnvConfig's tuple, the action count follows.
    (fine,) = [
        e for e in campaign.load_manifest(ROOT / "train" / "campaign-ladder.json") if e.name.endswith("dense-fine")
    ]
    assert fine.name == "formation-10-dense-fine" and fine.cfg.env.push_levels == (1.0, 0.25)
    assert fine.cfg.env.make().num_actions == 9 and campaign._line_label(fine.name, fine.cfg, None) == "dense-fine"


def test_a_curriculum_takes_steps_per_size_and_the_grid_continues_the_ladder():
    """``total_steps`` as a list gives each size of a curriculum its own budget (and is refused elsewhere, or of
    the wrong length); the paper's grid ends the ladder's coverage curricula at n = 20, then 30: the runs the two
    manifests share have the same config and source, so they are one folder of results/, trained once."""
    item = {"scene": "coverage", "n_agents": [2, 3, 5], "attention": "sparse", "curriculum": True}
    entries = campaign.expand({"grid": [{**item, "total_steps": [64, 128, 256]}]})
    assert [(e.name, e.cfg.learner.total_steps, e.source) for e in entries] == [
        ("coverage-2-sparse", 64, None),
        ("coverage-3-sparse-cur", 128, "coverage-2-sparse"),
        ("coverage-5-sparse-cur", 256, "coverage-3-sparse-cur"),
    ]
    with pytest.raises(ValueError, match=r"total_steps list needs one per n_agents \[2, 3, 5\], got \[64, 128\]"):
        campaign.expand({"grid": [{**item, "total_steps": [64, 128]}]})
    with pytest.raises(ValueError, match='list of total_steps .* needs "curriculum": true'):
        campaign.expand({"grid": [{"scene": "coverage", "n_agents": [2, 3], "total_steps": [64, 128]}]})
    grid = {e.name: e for e in campaign.load_manifest(ROOT / "train" / "campaign.json")}
    ladder = {e.name: e for e in campaign.load_manifest(ROOT / "train" / "campaign-ladder.json")}
    assert grid["coverage-30-sparse-cur"].source == "coverage-20-sparse-cur"  # a rung at 20 since 2026-12-24
    assert grid["coverage-20-sparse-cur"].source == "coverage-10-sparse-cur"
    assert grid["coverage-30-sparse-cur"].cfg.learner.total_steps == 20_000_000
    order = list(grid)  # at one size the manifest's order: the curricula, likelier to learn, before from scratch
    assert order.index("coverage-30-dense-cur") < order.index("coverage-30-sparse") < order.index("coverage-30-dense")
    shared = set(grid) & set(ladder)
    assert {"coverage-3-sparse", "coverage-5-dense-cur", "coverage-10-sparsemax-cur"} <= shared
    assert all(grid[n].cfg == ladder[n].cfg and grid[n].source == ladder[n].source for n in shared)


def test_the_ladder_lists_runs_with_the_same_programs_back_to_back():
    """A size's run from scratch and its curriculum run differ only in their first parameters, so their programs
    are the same; listed one after the other, the second compiles ahead from the persistent cache while the first
    trains (coverage-10-sparse-cur after coverage-10-sparse on an H200: 31.9 s, where the other coverage-10
    curricula took 57-92 s; a ladder run trains for about 30 s)."""
    from swarm_mjx import driver

    order = campaign.load_manifest(ROOT / "train" / "campaign-ladder.json")
    names = [e.name for e in order]
    for first in ("formation-10-sparsemax", "soccer-10-sparse", "soccer-10-dense"):
        i = names.index(first)
        assert names[i + 1] == f"{first}-cur", names[i : i + 2]
        assert driver.program_key(order[i].cfg) == driver.program_key(order[i + 1].cfg)


def test_campaign_bundles_unpacks_continues_and_reports(tmp_path):
    main = _cli()
    manifest, results = tmp_path / "m.json", tmp_path / "results"
    manifest.write_text(json.dumps(MANIFEST))
    common = ["--manifest", str(manifest), "--results", str(results)]

    # Budgets of a second: a call trains the run it starts for one chunk at least, which is all the test needs.
    assert main(["--budget", "1", *common, "--bundle-out", str(tmp_path / "lease1")]) == 0
    assert main(["--unpack", *map(str, _check_bundles(tmp_path / "lease1")), *common]) == 0
    assert _updates(results, SHORT) == [1, 2] and (results / SHORT / "eval.json").is_file()  # finished
    for name in campaign.FILES:
        assert (results / SHORT / name).is_file(), name
    # Finished, it has its parameters alone beside its checkpoint: what a curriculum run from it carries.
    assert (results / SHORT / runs.PARAMS).stat().st_size < (results / SHORT / runs.PORTABLE).stat().st_size
    ev = runs.read_rows(results / SHORT / "eval.jsonl")
    assert ev[0]["update"] == 0 and {"env_steps", "episodes", "success_rate", "reward_per_step"} <= set(ev[0])
    assert len(ev[0]["success_rate"]) == 1  # a list per seed
    assert restore.load_run(results / SHORT)[3].env.n_agents == 2  # a results/ folder loads for cross-play, video
    # A folder with its parameters alone (what a clone has of a curriculum source) loads the same parameters.
    alone = tmp_path / "alone"
    alone.mkdir()
    for name in ("config.json", runs.PARAMS):
        shutil.copy2(results / SHORT / name, alone / name)
    whole, cut = restore.load_seeds(results / SHORT)[2], restore.load_seeds(alone)[2]
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(cut), strict=True))
    (alone / runs.PARAMS).unlink()
    with pytest.raises(FileNotFoundError, match="nothing to load parameters from"):
        restore.load_seeds(alone)
    # The first call had no time left to start the second run, so two more calls: the second must continue
    # the first's rows.
    seen = []
    for lease in ("lease2", "lease3"):
        assert main(["--budget", "1", *common, "--bundle-out", str(tmp_path / lease)]) == 0
        (bundle,) = _check_bundles(tmp_path / lease)
        with tarfile.open(bundle) as tar:
            assert not any(m.name.startswith(SHORT) for m in tar.getmembers())  # finished runs are not retrained
        assert main(["--unpack", str(bundle), *common]) == 0
        seen.append(_updates(results, LONG))
        # Unfinished, its checkpoint is re-included for commit (--unpack reads --manifest's runs too).
        kept = [x for x in (results / campaign.KEEP_IGNORE).read_text().splitlines() if not x.startswith("#")]
        assert kept == [f"!/{LONG}/{runs.PORTABLE}"]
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
    assert "(+ 0 at earlier sizes)" not in (tmp_path / "report" / "table.md").read_text()  # runs from scratch
    assert campaign.head_start(tmp_path / "elsewhere", saved) is None  # an earlier size not at hand: unknown
    with pytest.raises(ValueError, match="a curriculum needs a list of two or more n_agents"):
        campaign.expand({"grid": [{"scene": "coverage", "n_agents": 3, "curriculum": True}]})

    # The second size's programs were compiled while the first trained (compile_ahead's default), the first's
    # side by side before it started: each compiled almost nothing itself.
    (call,) = runs.read_rows(results / campaign.CALLS)
    assert call["compile_ahead"] and "compiled_ahead_s" not in call["runs"][first.name]
    assert call["runs"][first.name]["prepared_s"] > 0 and "prepared_s" not in call["runs"][second.name]
    assert call["runs"][second.name]["compiled_ahead_s"] > 0
    rows = {e.name: runs.read_metrics(results / e.name) for e in (first, second)}
    assert rows[first.name][0]["compile_ahead_time"] > 0 and rows[second.name][0]["compile_ahead_time"] > 0
    compiled = max(rows[e.name][-1]["compile_time"] for e in (first, second))  # init, update, evaluations ready
    # Trained again compiling as it starts (from its source's parameters in results/ now), it trains the same.
    again = tmp_path / "again"
    shutil.copytree(results / first.name, again / first.name)
    (bundle,) = campaign.train([first, second], 300, again, tmp_path / "lease2", compile_ahead=False)
    campaign.unpack(bundle, again)
    redone = runs.read_metrics(again / second.name)
    timing = ("wall_time", "update_time", "compile_time", "compile_ahead_time")
    assert [{k: v for k, v in r.items() if k not in timing} for r in redone] == [
        {k: v for k, v in r.items() if k not in timing} for r in rows[second.name]
    ]
    assert redone[0]["compile_ahead_time"] == 0 and redone[-1]["compile_time"] > 2 * compiled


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


# ----- checkpoints git-ignored: progress.json, carrying, skipping ---------------------------------------
CURRICULUM = {  # coverage-2-sparse, coverage-2-dense, coverage-3-sparse-cur, coverage-3-dense-cur (smallest first)
    "defaults": {**MANIFEST["defaults"], "total_steps": 64},
    "grid": [{"scene": "coverage", "n_agents": [2, 3], "attention": ["sparse", "dense"], "curriculum": True}],
}


class _State(NamedTuple):
    params: np.ndarray
    opt_state: np.ndarray


def _fake_run(folder: Path, update: int, *, checkpoint: bool = True, evaluated: bool = False, size: int = 8) -> dict:
    """A run folder as ``unpack`` leaves it, without training: ``progress.json``, the checkpoint (``size``
    floats of parameters) unless ``checkpoint`` is False, ``eval.json`` if ``evaluated``. Returns the counters."""
    counters = {"update": update, "env_steps": 64 * update, "episodes": [2.0 * update]}
    folder.mkdir(parents=True, exist_ok=True)
    runs.write_json(folder / campaign.PROGRESS, counters)
    if checkpoint:  # parameters and, three times their size, optimiser moments, as a run's state holds
        state = _State(np.zeros(size, np.float32), np.zeros(3 * size, np.float32))
        runs.save_portable(folder / runs.PORTABLE, state, counters)
    if evaluated:
        runs.write_json(folder / "eval.json", {"success_rate": 1.0})
    return counters


def _no_training(monkeypatch):
    def run(*args, **kwargs):
        raise AssertionError("driver.run called: the campaign trained a run it should have left alone")

    monkeypatch.setattr(campaign.driver, "run", run)


def test_progress_and_finished_from_progress_json_without_checkpoint(tmp_path):
    (entry,) = campaign.expand({**MANIFEST, "grid": MANIFEST["grid"][1:]})  # coverage-2-sparse, 64 env steps
    folder = tmp_path / entry.name
    assert campaign.progress(folder) is None
    counters = _fake_run(folder, entry.cfg.learner.num_updates, evaluated=True)
    runs.save_portable(folder / runs.PORTABLE, {"params": np.zeros(4)}, {**counters, "update": 99})
    assert campaign.progress(folder)["update"] == 99  # the checkpoint, where there is one, before progress.json
    (folder / runs.PORTABLE).unlink()  # a clean clone: no checkpoint
    assert campaign.progress(folder) == counters
    assert campaign.finished(folder, entry)  # a finished run needs no checkpoint
    (line,) = campaign.status_lines([entry], tmp_path)
    assert line.startswith(f"done  {entry.name}") and "not here" not in line
    runs.write_json(folder / campaign.PROGRESS, {**counters, "update": 1})
    assert entry.cfg.learner.num_updates > 1 and not campaign.finished(folder, entry)
    (line,) = campaign.status_lines([entry], tmp_path)
    assert line.startswith("todo") and line.endswith(f"(its {runs.PORTABLE} is not here)")


def test_train_skips_runs_whose_checkpoint_did_not_travel(tmp_path, capsys, monkeypatch):
    _no_training(monkeypatch)
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    results = tmp_path / "results"
    _fake_run(results / short.name, short.cfg.learner.num_updates, checkpoint=False, evaluated=True)  # finished
    _fake_run(results / dense.name, 1, checkpoint=False)  # trained once, its checkpoint not carried
    entries = [short, dense, sparse_cur, dense_cur]
    assert campaign.train(entries, 300, results, tmp_path / "lease") == []
    out = capsys.readouterr().out
    assert (
        f"{dense.name}: skipped, not restarted: results/ records update 1 but {results / dense.name / runs.PORTABLE}"
        in out
    )
    assert f"{sparse_cur.name}: waits for {results / short.name / runs.PARAMS}: {short.name} is finished" in out
    lines = campaign.status_lines(entries, results)
    assert lines[2].endswith(f"(its start, {results / short.name / runs.PARAMS}, is not here)")
    assert lines[3].startswith(f"todo  {dense_cur.name}") and "not here" not in lines[3]  # it waits, no loss
    assert f"{dense_cur.name}: waits for {dense.name} to finish" in out
    assert "nothing trained: the 3 unfinished runs wait" in out
    assert campaign.progress(results / dense.name)["update"] == 1 and not (tmp_path / "lease").exists()


def test_train_starts_a_curriculum_run_from_its_sources_parameters_alone(tmp_path, monkeypatch):
    """A finished source whose checkpoint stayed behind but whose ``params.npz`` travelled starts its curriculum
    run: the run is trained (here: handed to the driver) with ``init_from`` the source's folder."""
    short, _, sparse_cur, _ = campaign.expand(CURRICULUM)
    results = tmp_path / "results"
    _fake_run(results / short.name, short.cfg.learner.num_updates, evaluated=True)
    runs.save_params_only(results / short.name / runs.PORTABLE, results / short.name / runs.PARAMS)
    (results / short.name / runs.PORTABLE).unlink()  # what a GPU call sees: only the carried parameters
    seen = []

    def run(cfg, resume=None, deadline=None, programs=None):
        seen.append((cfg, resume))
        return campaign.driver.Outcome(cfg.run.out, None, False)  # trained nothing, saved nothing

    monkeypatch.setattr(campaign.driver, "run", run)
    campaign.train([short, sparse_cur], 300, results, tmp_path / "lease")
    ((cfg, resume),) = seen
    assert cfg.run.init_from == results / short.name and cfg.env.n_agents == 3 and resume is None


def test_a_run_that_fails_loses_none_of_the_calls_other_runs(tmp_path, capsys, monkeypatch):
    """A run that raises (out of GPU memory, say) is reported and recorded; the call goes on to the next run and
    bundles every run's saved files, the failed one's checkpoint included, so that the next call resumes it."""
    short, dense, *_ = campaign.expand(CURRICULUM)
    failing = dense.name

    def run(cfg, resume=None, deadline=None, programs=None):
        name = cfg.run.out.name
        _fake_run(cfg.run.out, 1 if name == failing else cfg.learner.num_updates, evaluated=name != failing)
        if name == failing:
            raise RuntimeError("RESOURCE_EXHAUSTED: out of memory")
        return campaign.driver.Outcome(cfg.run.out, None, True)

    monkeypatch.setattr(campaign.driver, "run", run)
    results = tmp_path / "results"
    # The failing run first: the one after it still trains.
    (bundle,) = campaign.train([dense, short], 300, results, tmp_path / "lease", compile_ahead=False)
    out = capsys.readouterr()
    assert f"{failing}: failed (RuntimeError: RESOURCE_EXHAUSTED: out of memory)" in out.out
    assert "Traceback" in out.err
    campaign.unpack(bundle, results)
    (call,) = runs.read_rows(results / campaign.CALLS)
    assert call["runs"][failing]["error"] == "RuntimeError: RESOURCE_EXHAUSTED: out of memory"
    assert call["runs"][failing]["finished"] is False and call["runs"][short.name]["finished"] is True
    assert campaign.finished(results / short.name, short)
    assert campaign.progress(results / failing)["update"] == 1 and (results / failing / runs.PORTABLE).is_file()


def test_keep_needed_re_includes_sources_parameters_and_unfinished_checkpoints(tmp_path):
    """Only committed files reach a later session's checkout: ``keep_needed`` re-includes (in ``results/
    .gitignore``) the parameters of finished curriculum sources that an unfinished run starts from, written from
    the checkpoint where needed, and the checkpoints of unfinished runs, nothing else; git reads the file as such.
    A source whose runs have all finished is no longer kept."""
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    results = tmp_path / "results"
    _fake_run(results / short.name, short.cfg.learner.num_updates, evaluated=True)  # a finished source
    _fake_run(results / dense.name, 1)  # a source, unfinished
    kept = campaign.keep_needed([[short, dense, sparse_cur, dense_cur]], results)  # sparse_cur waits on short
    # The finished source's parameters (written from its checkpoint) and the unfinished run's checkpoint.
    assert kept == [results / dense.name / runs.PORTABLE, results / short.name / runs.PARAMS]
    assert kept[1].is_file() and not (results / dense.name / runs.PARAMS).exists()
    rules = [x for x in (results / campaign.KEEP_IGNORE).read_text().splitlines() if not x.startswith("#")]
    assert rules == [f"!/{dense.name}/{runs.PORTABLE}", f"!/{short.name}/{runs.PARAMS}"]
    if shutil.which("git") is None:
        return
    (tmp_path / ".gitignore").write_text("results/*/portable.npz\nresults/*/params.npz\n")  # as the repository's
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    ignored = subprocess.run(
        [
            "git",
            "-C",
            str(tmp_path),
            "check-ignore",
            f"results/{short.name}/{runs.PARAMS}",
            f"results/{dense.name}/{runs.PORTABLE}",
            f"results/{sparse_cur.name}/{runs.PARAMS}",
            f"results/{sparse_cur.name}/{runs.PORTABLE}",
        ],
        capture_output=True,
        text=True,
    ).stdout.split()
    assert ignored == [f"results/{sparse_cur.name}/{runs.PARAMS}", f"results/{sparse_cur.name}/{runs.PORTABLE}"]
    assert campaign.keep_needed([[short, dense, sparse_cur, dense_cur]], results) == kept  # again: the same
    # Once the only run it starts has finished, the source's parameters are no longer kept (only tracked ones
    # would stay, for tracked_unneeded to name); the unfinished run's checkpoint still is, and the parameters of
    # the sparse network's best run, now the larger curriculum run.
    _fake_run(results / sparse_cur.name, sparse_cur.cfg.learner.num_updates, evaluated=True)
    runs.save_params_only(results / sparse_cur.name / runs.PORTABLE, results / sparse_cur.name / runs.PARAMS)
    best = results / sparse_cur.name / runs.PARAMS
    assert campaign.keep_needed([[short, dense, sparse_cur, dense_cur]], results) == [kept[0], best]
    assert campaign.keep_needed([[short, dense, sparse_cur, dense_cur], [short, sparse_cur]], results) == [
        kept[0],
        best,
    ]


def test_a_run_marked_keep_keeps_its_parameters_once_finished_learnt_or_not(tmp_path):
    """``"keep": true`` in the manifest (formation-10's probes, formation-20): once the run has finished its
    parameters are kept (written from its checkpoint), even at 0.00 success; unfinished, its checkpoint is, as
    any unfinished run's; a curriculum passes the mark to each of its runs. Anything but a bool is refused."""
    grid = [{**MANIFEST["grid"][1], "keep": True}, {**MANIFEST["grid"][1], "attention": "dense"}]
    marked, other = campaign.expand({**MANIFEST, "grid": grid})
    assert marked.keep and not other.keep
    results = tmp_path / "results"
    _fake_run(results / marked.name, 1)
    assert campaign.keep_needed([[marked, other]], results) == [results / marked.name / runs.PORTABLE]
    for e in (marked, other):
        _fake_run(results / e.name, e.cfg.learner.num_updates, evaluated=True)
        runs.write_json(results / e.name / "eval.json", {"success_rate": 0.0})  # learnt nothing
    assert campaign.keep_needed([[marked, other]], results) == [results / marked.name / runs.PARAMS]
    assert (results / marked.name / runs.PARAMS).is_file() and not (results / other.name / runs.PARAMS).exists()
    chain = campaign.expand({**CURRICULUM, "grid": [{**CURRICULUM["grid"][0], "keep": True}]})
    assert all(e.keep for e in chain) and any(e.source for e in chain)
    with pytest.raises(ValueError, match='"keep" is true or false'):
        campaign.expand({**MANIFEST, "grid": [{**MANIFEST["grid"][1], "keep": "yes"}]})
    with pytest.raises(ValueError, match=r"grid item 0 has unknown keys \['kepp'\]; expected some of"):
        campaign.expand({**MANIFEST, "grid": [{**MANIFEST["grid"][1], "kepp": True}]})
    with pytest.raises(ValueError, match=r"\"defaults\" has unknown keys \['seeeds'\]"):
        campaign.expand({"defaults": {"seeeds": 3}, "grid": MANIFEST["grid"]})


def test_best_finished_is_the_largest_run_that_learnt_per_scene_and_network(tmp_path):
    """What a later session ships: per scene and network, the finished run with the most agents and then the
    highest final success, among those reaching ``BEST_SUCCESS`` whose parameters are here; none for soccer."""
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    entries, results = [short, dense, sparse_cur, dense_cur], tmp_path / "results"
    assert campaign.best_finished(entries, results) == []
    for e in entries:
        _fake_run(results / e.name, e.cfg.learner.num_updates, evaluated=True)
    assert campaign.best_finished(entries, results) == sorted([sparse_cur.name, dense_cur.name])
    runs.write_json(results / sparse_cur.name / "eval.json", {"success_rate": campaign.BEST_SUCCESS - 0.01})
    (results / dense_cur.name / runs.PORTABLE).unlink()  # its parameters are nowhere here
    assert campaign.best_finished(entries, results) == sorted([short.name, dense.name])
    _fake_run(results / short.name, short.cfg.learner.num_updates - 1, evaluated=True)  # not finished
    assert campaign.best_finished(entries, results) == [dense.name]
    # kept as a finished source's are: the parameters alone, written from the checkpoint (beside the unfinished
    # run's checkpoint)
    kept = [results / dense.name / runs.PARAMS, results / short.name / runs.PORTABLE]
    assert campaign.keep_needed([entries], results) == kept and kept[0].is_file()
    (soccer,) = campaign.expand({**MANIFEST, "grid": [{"scene": "soccer", "n_agents": 4, "attention": "sparse"}]})
    _fake_run(results / soccer.name, soccer.cfg.learner.num_updates, evaluated=True)
    runs.write_json(results / soccer.name / "eval.json", {"draw": 1.0})
    assert campaign.best_finished([soccer], results) == []


def test_rerun_moves_a_run_aside_so_it_trains_again(tmp_path):
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    entries, results = [short, dense, sparse_cur, dense_cur], tmp_path / "results"
    _fake_run(results / short.name, short.cfg.learner.num_updates, checkpoint=False, evaluated=True)
    with pytest.raises(ValueError, match=r"not runs of the manifest: \['coverage-9-sparse'\]"):
        campaign.rerun([short.name, "coverage-9-sparse"], results, entries)
    with pytest.raises(ValueError, match=f"no folder in {results} for \\['{dense.name}'\\]"):
        campaign.rerun([short.name, dense.name], results, entries)
    assert (results / short.name).is_dir()  # nothing moved on an error
    assert campaign.finished(results / short.name, short)
    (archived,) = campaign.rerun([short.name], results, entries)
    assert archived.parent == results / campaign.ARCHIVE and archived.name.startswith(short.name + "-")
    assert (archived / "eval.json").is_file() and not (results / short.name).exists()
    assert campaign.status_lines(entries, results)[0].startswith(f"todo  {short.name}")
    # Trained and archived again within the same second, and a name given twice: a folder of its own each time,
    # beside the first, never inside it.
    for _ in range(2):
        _fake_run(results / short.name, short.cfg.learner.num_updates, checkpoint=False, evaluated=True)
        (again,) = campaign.rerun([short.name, short.name], results, entries)
        assert again.parent == results / campaign.ARCHIVE and (again / "eval.json").is_file()
    assert len(list((results / campaign.ARCHIVE).iterdir())) == 3 and not list(archived.glob(f"{short.name}*"))


def test_carry_paths_in_train_order_within_limits(tmp_path, capsys):
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    results = tmp_path / "results"
    entries = [short, dense, sparse_cur, dense_cur]
    assert campaign.carry_paths(entries, results) == []  # nothing trained yet: every run starts from scratch
    _fake_run(results / short.name, short.cfg.learner.num_updates, evaluated=True)  # finished: a source only
    _fake_run(results / dense.name, 1, size=4096)  # unfinished: continues from its checkpoint
    mine, source = results / dense.name / runs.PORTABLE, results / short.name / runs.PARAMS
    # dense-cur waits: its source is unfinished. The finished source travels as its parameters alone, written
    # here from its checkpoint (it was unpacked before params.npz existed), a quarter of the checkpoint here.
    assert campaign.carry_paths(entries, results) == [mine, source]
    assert f"{sparse_cur.name}: wrote {source}" in capsys.readouterr().err
    assert source.stat().st_size < (results / short.name / runs.PORTABLE).stat().st_size
    got, meta = runs.load_params(source, np.ones(8, np.float32))  # the fake's parameters: 8 "seeds" of a scalar
    assert np.array_equal(got, np.zeros(8)) and meta["update"] == short.cfg.learner.num_updates
    assert campaign.carry_paths(entries, results) == [mine, source] and capsys.readouterr().err == ""
    # A curriculum run with a checkpoint of its own continues from it, not from its source.
    _fake_run(results / sparse_cur.name, 1)
    assert campaign.carry_paths(entries, results) == [mine, results / sparse_cur.name / runs.PORTABLE]
    (results / sparse_cur.name / runs.PORTABLE).unlink()
    (results / sparse_cur.name / campaign.PROGRESS).unlink()
    # Limits: a path count, and a byte total the next path would pass; the rest is named on stderr.
    assert campaign.carry_paths(entries, results, max_paths=1) == [mine]
    assert "carry: 1 checkpoints" in capsys.readouterr().err
    assert campaign.carry_paths(entries, results, limit_bytes=mine.stat().st_size) == [mine]
    assert f"leaves 1 for a later call, from {source}" in capsys.readouterr().err
    assert campaign.carry_paths(entries, results, limit_bytes=mine.stat().st_size - 1) == []
    # A needed checkpoint that is not here is named on stderr, not listed.
    source.unlink()
    (results / short.name / runs.PORTABLE).unlink()
    mine.unlink()
    assert campaign.carry_paths(entries, results) == []
    err = capsys.readouterr().err
    start = results / short.name / runs.PORTABLE
    assert f"{dense.name}: {mine} is not on this machine" in err and f"{sparse_cur.name}: {start} (its start)" in err
    main = _cli()
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps(CURRICULUM))
    _fake_run(results / dense.name, 1)
    assert main(["--carry", "--manifest", str(manifest), "--results", str(results), "--carry-limit-mib", "1"]) == 0
    assert capsys.readouterr().out == f"{mine}\n"


def _bundle(tmp_path: Path, name: str, counters: dict, *, with_progress: bool) -> Path:
    """A bundle of one run as ``write_bundle`` makes it (with ``progress.json``) or as bundles made before it
    existed (without)."""
    work = tmp_path / f"work-{counters['update']}-{with_progress}"
    (work / name).mkdir(parents=True)
    runs.save_portable(work / name / runs.PORTABLE, {"params": np.zeros(4)}, counters)
    (work / name / "metrics.jsonl").write_text(json.dumps({"update": counters["update"]}) + "\n")
    if with_progress:
        runs.write_json(work / name / campaign.PROGRESS, {**counters, "update": -1})  # unpack trusts the checkpoint
    call = {"started": f"t{counters['update']}", "runs": {name: counters}}
    out = tmp_path / f"bundles-{counters['update']}-{with_progress}"
    when = campaign.datetime(2026, 12, 21, tzinfo=campaign.UTC)
    (path,) = campaign.write_bundle(work, [name], call, out, when)
    if not with_progress:
        with tarfile.open(path) as tar:
            assert campaign.PROGRESS not in {Path(m.name).name for m in tar.getmembers()}
    return path


def test_unpack_writes_progress_json_and_never_rolls_back(tmp_path):
    results, name = tmp_path / "results", "coverage-3-sparse"
    old = {"update": 3, "env_steps": 192, "episodes": [6.0]}
    assert campaign.unpack(_bundle(tmp_path, name, old, with_progress=False), results) == [name]
    assert runs.read_json(results / name / campaign.PROGRESS) == old  # derived from the bundle's checkpoint
    assert (results / name / runs.PORTABLE).is_file()
    new = {"update": 5, "env_steps": 320, "episodes": [10.0]}
    newer = _bundle(tmp_path, name, new, with_progress=True)
    (results / name / runs.PORTABLE).unlink()  # a clone without the checkpoint: progress.json still guards
    assert campaign.unpack(_bundle(tmp_path, name, {**old, "update": 2}, with_progress=True), results) == []
    assert campaign.unpack(newer, results) == [name]
    assert runs.read_json(results / name / campaign.PROGRESS) == new == campaign.progress(results / name)
    assert _updates(results, name) == [5]
    assert not (results / name / runs.PARAMS).exists()  # unfinished (no eval.json): it continues, whole
    assert not list(results.rglob("*.tmp"))


def test_versus_report_leaves_out_a_soccer_run_without_checkpoint(tmp_path, capsys):
    from swarm_mjx import config

    results, name = tmp_path / "results", "soccer-4-sparse"
    _fake_run(results / name, 1, checkpoint=False)
    config.write(results / name / "config.json", config.preset("ppo", "smoke"))
    assert campaign.versus_report(results, tmp_path / "out", episodes=1) == []
    assert (
        f"{name}: left out of the versus table: neither {runs.PORTABLE} nor {runs.PARAMS} of it is here"
        in capsys.readouterr().out
    )


def test_unpack_names_tracked_checkpoints_no_later_call_needs(tmp_path):
    """A checkpoint committed while its run was unfinished stays tracked when the run finishes: ``tracked_unneeded``
    names it (and nothing ``keep_needed`` keeps, nor untracked files), so that ``--unpack`` can say to untrack it."""
    if shutil.which("git") is None:
        return
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    results = tmp_path / "results"
    _fake_run(results / short.name, short.cfg.learner.num_updates, evaluated=True)  # a finished source
    _fake_run(results / dense.name, 1)  # unfinished: its checkpoint is kept
    _fake_run(results / sparse_cur.name, sparse_cur.cfg.learner.num_updates, evaluated=True)  # finished, no source
    assert campaign.tracked_unneeded(results, []) == []  # not a work tree: nothing to untrack
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    kept = campaign.keep_needed([[short, dense, sparse_cur, dense_cur]], results)
    finished_checkpoint = results / sparse_cur.name / runs.PORTABLE
    subprocess.run(["git", "-C", str(tmp_path), "add", "-f", *map(str, [*kept, finished_checkpoint])], check=True)
    assert campaign.tracked_unneeded(results, kept) == [finished_checkpoint]
    assert campaign.tracked_unneeded(results, [*kept, finished_checkpoint]) == []


def test_the_table_gives_env_steps_to_50_and_80_percent_success():
    """The first evaluation whose mean over seeds reaches each level, this size's steps and, for a curriculum
    run, with its earlier sizes' as well; "not reached" where none does; none for soccer's outcomes."""
    ev = [
        {"env_steps": s, "success_rate": rates, "reward_per_step": [0.0, 0.0]}
        for s, rates in ((0, [0.0, 0.2]), (100, [0.9, 0.2]), (200, [0.6, 0.5]), (300, [1.0, 0.7]))
    ]
    assert [campaign.steps_to(ev, level) for level in (0.5, 0.8, 0.9)] == [100, 300, None]  # means .55, .55, .85
    assert campaign.steps_to([], 0.5) is None
    cfg = campaign.config.preset("ppo", "smoke")
    row = {**campaign._table_row("coverage-5-sparse-cur", cfg, Path("nowhere"), ev), "head_start": {"env_steps": 50}}
    assert row["steps_to"] == {"0.5": 100, "0.8": 300}
    assert "| 100 (150 in all) / 300 (350 in all) | – / – |" in campaign._markdown([row])  # no metrics.jsonl
    row = {**campaign._table_row("coverage-5-sparse", cfg, Path("nowhere"), ev[:2]), "head_start": None}
    assert campaign._markdown([row]).endswith("| 100 / not reached | – / – |\n")
    # Seconds of training to those env steps: the updates to the first with as many, times the median update
    # time (the first update's compile left out: 40 s here).
    train = [{"env_steps": s, "update_time": t} for s, t in ((50, 40.0), (100, 1.5), (200, 2.5), (300, 1.0))]
    got = [campaign.train_seconds_to(train, s) for s in (None, 0, 100, 150, 300, 400)]
    assert got == [None, 0.0, 2 * 2.0, 3 * 2.0, 4 * 2.0, None]
    row["seconds_to"] = {"0.5": 4.0, "0.8": None}
    assert campaign._markdown([row]).endswith("| 100 / not reached | 4 / – |\n")
    soccer = [{"env_steps": 0, "draw": [1.0], "goal_blue": [0.0], "goal_red": [0.0], "reward_per_step": [0.0]}]
    row = campaign._table_row("soccer-4-sparse", cfg, Path("nowhere"), soccer)
    assert "steps_to" not in row and row["outcome"] == "draw"  # by name, as the docs say, not by the keys' order


def test_device_trim_carries_only_what_the_call_needs_and_untrim_restores_the_index(tmp_path, monkeypatch):
    """A device call carries every tracked file: ``trim_for_call`` untracks the committed checkpoints the next call
    does not need (within the limit), and hides them from git, the files staying here; ``untrim`` (``--unpack``
    calls it) gives back the index and ``results/.gitignore`` as committed, so nothing is committed deleted."""
    if shutil.which("git") is None:
        return
    short, dense, sparse_cur, dense_cur = campaign.expand(CURRICULUM)
    monkeypatch.chdir(tmp_path)  # results/ relative, as train/campaign.py's default
    entries, results = [short, dense, sparse_cur, dense_cur], Path("results")
    (tmp_path / ".gitignore").write_text("results/*/portable.npz\nresults/*/params.npz\n")  # as the repository's
    _fake_run(results / short.name, short.cfg.learner.num_updates, evaluated=True)  # a finished source
    _fake_run(results / dense.name, 1)  # unfinished: its checkpoint is kept
    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    kept = campaign.keep_needed([entries], results)  # dense's checkpoint, short's parameters (sparse_cur waits)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "results"], check=True)

    def tracked() -> list[str]:
        return subprocess.run([*git, "ls-files", "results"], capture_output=True, text=True).stdout.split()

    def status() -> str:
        return subprocess.run([*git, "status", "--porcelain"], capture_output=True, text=True).stdout

    before, committed_ignore = tracked(), (results / campaign.KEEP_IGNORE).read_text()
    assert {p.as_posix() for p in kept} <= set(before)
    total = campaign.travelling_bytes(results)
    # The limit holds dense's checkpoint (the call's first run) but not short's parameters as well.
    limit = (results / dense.name / runs.PORTABLE).stat().st_size
    dropped = campaign.trim_for_call(entries, results, limit)
    assert dropped == [results / short.name / runs.PARAMS] and dropped[0].is_file()  # untracked, still here
    assert (
        f"results/{short.name}/{runs.PARAMS}" not in tracked() and f"results/{dense.name}/{runs.PORTABLE}" in tracked()
    )
    others = [*git, "ls-files", "--others", "--exclude-standard"]  # ignored now: not travelling as untracked either
    assert subprocess.run(others, capture_output=True, text=True).stdout == ""
    assert campaign.travelling_bytes(results) < total - dropped[0].stat().st_size + 1024
    with pytest.raises(ValueError, match="trimmed already"):
        campaign.trim_for_call(entries, results, limit)
    commit = [*git, "commit", "-q", "--allow-empty", "-m", "while trimmed"]
    refused = subprocess.run(commit, capture_output=True, text=True)  # the guard hook: it would commit the trim
    assert refused.returncode != 0 and "--device-untrim" in refused.stderr
    assert campaign.untrim(results) == [dropped[0].resolve()]
    assert tracked() == before and (results / campaign.KEEP_IGNORE).read_text() == committed_ignore
    assert status() == "" and campaign.untrim(results) == []  # as committed; a second untrim does nothing
    assert subprocess.run(commit).returncode == 0  # the guard went with the trim
    edited = committed_ignore + "# an edit not committed yet\n"  # untrim gives back the file as it was, not HEAD's
    (results / campaign.KEEP_IGNORE).write_text(edited)
    campaign.trim_for_call(entries, results, limit)
    campaign.untrim(results)
    assert (results / campaign.KEEP_IGNORE).read_text() == edited and tracked() == before


def test_transfer_report_plays_every_seed_of_each_coverage_run_at_other_sizes(tmp_path):
    """``--report --transfer``: each coverage run's seeds, without retraining, at the sizes asked (the paper's
    transfer of its n = 30 policies), in the env they trained in but for n; the scores are
    ``evaluate.make_periodic``'s, per seed, with the same key for every run; runs of other scenes are left out,
    and sizes below 1 raise."""
    import dataclasses

    import jax

    from swarm_mjx import config, evaluate

    results = tmp_path / "results"
    (entry,) = campaign.expand({**MANIFEST, "grid": [{"scene": "coverage", "n_agents": 2, "attention": "sparse"}]})
    cfg = dataclasses.replace(entry.cfg, run=dataclasses.replace(entry.cfg.run, num_seeds=2))
    env, learner = restore.build(cfg)
    init = jax.jit(learner.init)
    state = jax.tree.map(lambda *x: np.stack(x), *(init(jax.random.PRNGKey(s)) for s in (3, 4)))
    for name, c in ((entry.name, cfg), ("soccer-4-sparse", config.preset("ppo", "smoke"))):
        (results / name).mkdir(parents=True)
        config.write(results / name / "config.json", c)
    runs.save_portable(results / entry.name / runs.PORTABLE, learner.portable(state), {"update": 1, "env_steps": 64})
    assert campaign.transfer_report(tmp_path / "nothing", tmp_path / "out", [2]) == []
    with pytest.raises(ValueError, match="sizes and episodes must be >= 1"):
        campaign.transfer_report(results, tmp_path / "out", [0])

    json_path, md_path = campaign.transfer_report(results, tmp_path / "out", [2, 3], episodes=2)
    (row,) = runs.read_json(json_path)["runs"]  # the soccer run is left out
    assert row["run"] == entry.name and row["trained_n"] == 2 and row["env_steps"] == 64
    keys = jax.random.split(jax.random.PRNGKey(11), 2)
    for n in (2, 3):  # in the env it trained in (the smoke preset's 10-step episodes), at n agents
        played = cfg.env.at_size(n).make()
        assert played.config.episode_length == cfg.env.episode_length == 10
        want = evaluate.make_periodic(played, learner.network, 2)(state.params, keys)
        assert row[str(n)]["success_rate"] == pytest.approx(np.asarray(want["success_rate"]).tolist())
        assert row[str(n)]["reward_per_step"] == pytest.approx(np.asarray(want["reward_per_step"]).tolist())
    assert f"| {entry.name} | 2 | 64 |" in md_path.read_text()
    # Its parameters gone (a finished run's are not kept once no later run needs them), the table takes the
    # scores kept in the run's folder, marked; not for a size it was not scored at, nor once it trained on.
    runs.write_json(results / entry.name / campaign.PROGRESS, {"update": 1, "env_steps": 64, "episodes": [0, 0]})
    (results / entry.name / runs.PORTABLE).unlink()  # what --unpack leaves: progress.json, no checkpoint
    json_path, md_path = campaign.transfer_report(results, tmp_path / "again", [2, 3], episodes=2)
    assert runs.read_json(json_path)["runs"] == [row]
    assert f"| {entry.name} * | 2 | 64 |" in md_path.read_text() and "scored when its parameters" in md_path.read_text()
    assert campaign.transfer_report(results, tmp_path / "other", [2, 5], episodes=2) == []
    assert campaign.transfer_report(results, tmp_path / "other", [2], episodes=3) == []
    runs.write_json(results / entry.name / campaign.PROGRESS, {"update": 2, "env_steps": 128, "episodes": [0, 0]})
    assert campaign.transfer_report(results, tmp_path / "other", [2], episodes=2) == []


def test_each_ended_run_is_bundled_at_once_so_a_killed_call_returns_it(tmp_path, monkeypatch):
    """A device machine kills a command at its limit with no signal first: the runs that ended before are in
    ``sofar`` bundles by then (the call's record marked interim), which unpack as a finished call's would. The
    final bundles replace them in the lease's folder, and the final record replaces the interim one."""
    short, dense, *_ = campaign.expand(CURRICULUM)
    lease = tmp_path / "lease"
    seen = {}

    def run(cfg, resume=None, deadline=None, programs=None):
        name = cfg.run.out.name
        if name == dense.name:  # the second run: what the lease's folder holds while it trains
            seen["files"] = sorted(p.name for p in lease.iterdir())
            for p in lease.iterdir():
                shutil.copy(p, tmp_path / p.name)
        _fake_run(cfg.run.out, cfg.learner.num_updates, evaluated=True)
        return campaign.driver.Outcome(cfg.run.out, None, True)

    monkeypatch.setattr(campaign.driver, "run", run)
    results, killed = tmp_path / "results", tmp_path / "killed"
    final = campaign.train([short, dense], 300, results, lease, compile_ahead=False)
    (interim,) = seen["files"]
    assert "-sofar1" in interim and interim.endswith(".tar")  # plain tar: written again after every run
    # The call as if killed while the second run trained: the interim bundle alone comes back.
    assert campaign.unpack(tmp_path / interim, killed) == [short.name]
    assert campaign.finished(killed / short.name, short) and not (killed / dense.name).exists()
    (call,) = runs.read_rows(killed / campaign.CALLS)
    assert call["interim"] is True and list(call["runs"]) == [short.name]
    # The call that ended: only its final bundles are left, and they replace the interim record.
    assert sorted(p.name for p in lease.iterdir()) == sorted(p.name for p in final)
    assert all("sofar" not in p.name for p in final)
    for bundle in final:
        campaign.unpack(bundle, killed)
    (call,) = runs.read_rows(killed / campaign.CALLS)
    assert "interim" not in call and set(call["runs"]) == {short.name, dense.name}
    assert campaign.finished(killed / dense.name, dense)
    campaign.unpack(tmp_path / interim, killed)  # an interim bundle unpacked after the final: changes nothing
    assert runs.read_rows(killed / campaign.CALLS) == [call]
