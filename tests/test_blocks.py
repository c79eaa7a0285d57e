"""The learned graph's block structure (``evaluate.block_structure``, scripts/block_structure.py): how much of an
agent's attention goes to itself, its own group and the other groups, and how much of it is exactly zero."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import subprocess_env

import swarm_mjx
from swarm_mjx import blocks, evaluate
from swarm_mjx.nn import make_network

ROOT = Path(__file__).parents[1]


def test_block_structure_splits_each_row_into_self_within_and_across():
    """Two groups of two, one hop, relation and head, two steps: the sums, per-entry means and zeros by hand."""
    groups = np.array([0, 1, 0, 1])  # agents 0 and 2 together, 1 and 3 together
    step0 = np.array(  # row i: self, the group mate, the two others
        [
            [0.5, 0.0, 0.5, 0.0],
            [0.0, 0.2, 0.0, 0.8],
            [0.3, 0.3, 0.4, 0.0],
            [0.25, 0.25, 0.25, 0.25],
        ]
    )
    weights = np.stack([step0, np.eye(4)])[:, None, None, None]  # [T=2, L, R, H, N, N]
    got = evaluate.block_structure(weights, np.ones((4, 4), bool), groups)
    side = got["hops"][0][0]  # hop 0, relation 0
    assert side["self"]["entries"] == 4 and side["within"]["entries"] == 4 and side["across"]["entries"] == 8
    # step 0's rows give themselves .5, .2, .4, .25; step 1's give themselves everything
    assert side["self"]["mass"] == pytest.approx((0.5 + 0.2 + 0.4 + 0.25 + 4) / 8)
    assert side["within"]["mass"] == pytest.approx((0.5 + 0.8 + 0.3 + 0.25) / 8)
    assert side["across"]["mass"] == pytest.approx((0.0 + 0.0 + 0.3 + 0.5) / 8)
    assert side["across"]["mean_weight"] == pytest.approx(0.8 / 16)
    assert side["within"]["zeros"] == pytest.approx(4 / 8)  # step 1's four
    assert side["across"]["zeros"] == pytest.approx((5 + 8) / 16)
    assert got["zeros"] == pytest.approx((5 + 12) / 32)
    # an entry the mask forbids counts nowhere: row 0 may not attend to agent 1
    mask = np.ones((4, 4), bool)
    mask[0, 1] = False
    masked = evaluate.block_structure(weights, mask, groups)["hops"][0][0]
    assert masked["across"]["entries"] == 7 and masked["across"]["zeros"] == pytest.approx(11 / 14)


def test_a_team_game_has_one_relation_a_side_and_each_row_sums_to_one():
    """Soccer's network (teammates and opponents as two relations): the teammates' relation has no entries across
    teams and the opponents' none within; its rows give self + within 1 and across 1. Evaluating a GNN reports
    the blocks of its episode; MAAC's network, without per-head weights, none."""
    env = swarm_mjx.make("soccer", n_agents=4, episode_length=6)
    net = make_network("sparse", env.num_actions, multi_relational=True, hidden=16, qkv_dim=16)
    params = net.init(jax.random.PRNGKey(0), jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    got = evaluate.evaluate(env, net, params, jax.random.PRNGKey(1), 2)["blocks"]
    for teammates, opponents in got["hops"]:
        assert teammates["across"]["entries"] == 0 and teammates["across"]["mass"] is None
        assert opponents["within"]["entries"] == 0 and opponents["self"]["entries"] == 0
        assert teammates["self"]["mass"] + teammates["within"]["mass"] == pytest.approx(1.0, abs=1e-5)
        assert opponents["across"]["mass"] == pytest.approx(1.0, abs=1e-5)
    hop = blocks.sides(got)[-1]  # the last hop's, as teammates is now
    assert hop["within"] == {k: teammates["within"][k] for k in ("entries", *blocks.STATS)}
    from swarm_mjx.learners import maac

    env = swarm_mjx.make("coverage", n_agents=3, episode_length=4)
    net = maac.MAAC(num_actions=5, policy_hidden=16, critic_hidden=32)
    params = net.init(jax.random.PRNGKey(0), jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)
    assert "blocks" not in evaluate.evaluate(env, net, params, jax.random.PRNGKey(1), 2)


def test_the_script_averages_episodes_then_gives_mean_and_spread_over_seeds():
    def one(mass: float, zeros: float) -> dict:
        side = {"entries": 2, "mass": mass, "mean_weight": mass / 2, "zeros": zeros}
        empty = {"entries": 0, "mass": None, "mean_weight": None, "zeros": None}
        return {"zeros": zeros, "hops": [[{"self": empty, "within": side, "across": side}]]}

    # seed 0's episodes average to .2 mass, seed 1's to .4
    summary = blocks.summarise([[one(0.1, 0.0), one(0.3, 0.5)], [one(0.4, 1.0), one(0.4, 1.0)]])
    within = summary["hops"][0]["within"]
    assert within["entries"] == 2 and summary["hops"][0]["self"] is None
    assert within["mass"]["seeds"] == [0.2, 0.4] and within["mass"]["mean"] == pytest.approx(0.3)
    assert within["mass"]["std"] == pytest.approx(0.1) and summary["zeros"]["seeds"] == [0.25, 1.0]
    table = blocks.markdown([{"run": "r", "seeds": 2, **summary}])
    assert table.splitlines()[-1] == (
        "| r | 2 | 1 | – / 0.30 ± 0.10 / 0.30 ± 0.10 | 0.15 ± 0.05 / 0.15 ± 0.05 | – / 0.62 ± 0.38 / 0.62 ± 0.38 "
        "| 0.62 ± 0.38 |"
    )


def test_the_script_measures_a_shipped_policy(tmp_path):
    """``scripts/block_structure.py``: one row per policy in its JSON, a hop each with the three sides."""
    out = tmp_path / "blocks.json"
    cmd = [sys.executable, "scripts/block_structure.py", "--pretrained", "formation-4-sparse-cpu", "--episodes", "1"]
    done = subprocess.run(
        [*cmd, "--out", str(out)], cwd=ROOT, env=subprocess_env(), capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    (row,) = json.loads(out.read_text())
    assert row["run"] == "formation-4-sparse-cpu" and row["n"] == 4 and row["seeds"] == 1 and len(row["hops"]) == 2
    assert all(
        hop[side]["entries"] == want for hop in row["hops"] for side, want in zip(blocks.SIDES, (4, 4, 8), strict=True)
    )
    assert "| formation-4-sparse-cpu | 1 | 2 |" in done.stdout


def test_the_campaign_report_measures_each_run_with_parameters(tmp_path, capsys):
    """``campaign.blocks_report`` (``--report --blocks``): a row per run whose parameters are here, each seed
    measured on its own (seeds reversed, their figures come back reversed); a run without them is named, left out."""
    import dataclasses

    from swarm_mjx import campaign, config, restore, runs

    results, name = tmp_path / "results", "soccer-4-sparse"
    cfg = config.preset("ppo", "smoke")
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, num_seeds=2))
    env, learner = restore.build(cfg)
    init = jax.jit(learner.init)
    state = jax.tree.map(lambda *x: np.stack(x), *(init(jax.random.PRNGKey(s)) for s in (3, 4)))
    for folder, tree in ((name, state), ("reversed", jax.tree.map(lambda x: x[::-1], state))):
        (results / folder).mkdir(parents=True)
        config.write(results / folder / "config.json", cfg)
        runs.save_portable(results / folder / runs.PORTABLE, learner.portable(tree), {"update": 1, "env_steps": 64})
    (results / "no-params").mkdir()
    config.write(results / "no-params" / "config.json", cfg)
    assert campaign.blocks_report(tmp_path / "nothing", tmp_path / "out") == []

    json_path, md_path = campaign.blocks_report(results, tmp_path / "out", episodes=2)
    assert "no-params: left out of the blocks table" in capsys.readouterr().out
    table = runs.read_json(json_path)
    assert table["episodes_per_seed"] == 2 and [r["run"] for r in table["runs"]] == ["reversed", name]
    back, row = table["runs"]
    assert row["seeds"] == 2 and row["env_steps"] == 64 and len(row["hops"]) == 2  # hops
    seeds = row["hops"][-1]["within"]["mass"]["seeds"]
    assert back["hops"][-1]["within"]["mass"]["seeds"] == seeds[::-1]
    assert f"| {name} | 2 | 1 |" in md_path.read_text()
