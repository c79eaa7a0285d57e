"""scripts/ladder_summary.py: the curriculum tables in docs/RESULTS.md come from it."""

import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "ladder_summary", Path(__file__).parents[1] / "scripts" / "ladder_summary.py"
)
ladder_summary = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ladder_summary)


def _record(path: Path, seed: int, to_80, greedy: float, train: float, nlr: str = "1.0") -> Path:
    curve = [{"success_rate": 0.1, "train_success": 0.1}, {"success_rate": greedy, "train_success": train}]
    row = {"n_agents": 5, "attention": "sparse-init-sparsemax", "seed": seed, "to_80": to_80, "curve": curve}
    args = {"curriculum": "True", "normaliser_lr_scale": nlr}
    path.write_text(json.dumps({"args": args, "rows": [row]}))
    return path


def test_summary_pools_seeds_and_reports_greedy_not_training_success(tmp_path: Path) -> None:
    paths = [
        _record(tmp_path / "a.json", 1, None, 0.6, 0.2),
        _record(tmp_path / "b.json", 0, 180224, 0.9, 0.5),
        _record(tmp_path / "c.json", 0, None, 0.3, 0.9, nlr="0.1"),
    ]
    table = ladder_summary.summarise(paths)
    assert [t["variant"] for t in table] == [
        "sparse-init-sparsemax curriculum",
        "sparse-init-sparsemax nlr=0.1 curriculum",
    ]
    pooled = table[0]
    assert pooled["seeds"] == [0, 1] and pooled["to_80"] == [180224, None] and pooled["reached_80"] == 1
    assert pooled["last_success"] == [0.9, 0.6]  # the last greedy evaluation, not train_success
    assert pooled["mean_last_success"] == pytest.approx(0.75)


def test_summary_rejects_a_file_that_is_not_a_ladder_record(tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="x.json: expected a scripts/ladder_cpu.py JSON"):
        ladder_summary.summarise([path])
    twice = [_record(tmp_path / "a.json", 0, None, 0.5, 0.5), _record(tmp_path / "b.json", 0, None, 0.5, 0.5)]
    with pytest.raises(ValueError, match="seed 0 is in both .*a.json and .*b.json"):
        ladder_summary.summarise(twice)


def test_compare_names_both_variants_and_rejects_an_unknown_one(tmp_path: Path) -> None:
    paths = [_record(tmp_path / f"{k}.json", k, 1000 if k < 2 else None, 0.9 if k < 2 else 0.2, 0.5) for k in range(4)]
    paths += [_record(tmp_path / f"n{k}.json", k, None, 0.1, 0.5, nlr="0.1") for k in range(4)]
    table = ladder_summary.summarise(paths)
    line = ladder_summary.compare(table, "sparse-init-sparsemax curriculum", "sparse-init-sparsemax nlr=0.1 curriculum")
    assert "2 of 4" in line and "0 of 4" in line and "Fisher p = 0.43" in line  # 2/4 against 0/4: p = 6/14
    with pytest.raises(ValueError, match="no variant 'dense' at n=5"):
        ladder_summary.compare(table, "dense", "sparse-init-sparsemax curriculum")
