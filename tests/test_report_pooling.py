"""stage=report pools runs of one method (evaluation seeds) into one row and compares methods paired."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dugmr.benchmark import report
from dugmr.benchmark.metrics import summarize


def _run(root: Path, name: str, method: str, seed: int, outcomes: list[str]) -> Path:
    d = root / name
    d.mkdir(parents=True)
    recs = [
        {
            "task": t, "density": "low", "seed": t, "eval_seed": seed, "train_seed": None, "outcome": o,
            "steps": 50, "time_s": 5.0, "path_length_m": 1.0, "mean_speed_mps": 0.2, "min_clearance_m": 0.3,
        }
        for t, o in enumerate(outcomes)
    ]  # fmt: skip
    (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    summary = {"method": method, "benchmark": "clinical", **summarize(recs), "machine": {"cpu_model": "cpu A"}}
    (d / "summary.json").write_text(json.dumps(summary))
    return d


def test_runs_of_one_method_pool_into_one_row_with_its_episodes(tmp_path):
    _run(tmp_path, "m_s0", "m", 0, ["success", "collision", "success", "timeout"])
    _run(tmp_path, "m_s1", "m", 1, ["success", "success", "success", "timeout"])
    _run(tmp_path, "other", "o", 0, ["collision"] * 4)
    rows = report.aggregate(report.collect([str(tmp_path / "*")], "clinical"))
    by = {s["method"]: s for _, s in rows}
    assert set(by) == {"m", "o"}
    m = by["m"]
    assert m["episodes"] == 8 and m["seeds"] == [0, 1] and len(m["runs"]) == 2
    assert m["success_rate"] == pytest.approx(5 / 8) and m["ci_method"].startswith("task-cluster")
    assert m["seed_spread"]["success"]["per_seed"] == {"0": 0.5, "1": 0.75}
    assert by["o"]["episodes"] == 4 and by["o"]["runs"] == [report._rel(tmp_path / "other" / "summary.json")]


def test_the_same_episode_in_two_runs_is_refused(tmp_path):
    _run(tmp_path, "a", "m", 0, ["success", "collision"])
    _run(tmp_path, "b", "m", 0, ["success", "success"])  # the same (task, seed) again
    with pytest.raises(ValueError, match=r"is in both"):
        report.aggregate(report.collect([str(tmp_path / "*")], "clinical"))


def test_comparisons_pair_pooled_rows_by_task_and_seed(tmp_path):
    for s in (0, 1):
        _run(tmp_path, f"a{s}", "a", s, ["collision", "collision", "success"])
        _run(tmp_path, f"b{s}", "b", s, ["success", "collision", "success"])
    rows = report.aggregate(report.collect([str(tmp_path / "*")], "clinical"))
    out = report.comparisons(rows, [["a", "b"], ["a", "missing"]])
    assert [c["outcome"] for c in out] == ["success", "collision"]  # the pair with a missing method is skipped
    succ = out[0]
    assert succ["pairs"] == 6 and succ["tasks"] == 3 and succ["only_a"] == 0 and succ["only_b"] == 2
    assert succ["difference"] == pytest.approx(2 / 6)
    text = "\n".join(report.render_comparisons(out))
    assert "| a | b | success | 6 |" in text
