"""scripts/paired_outcomes.py: exact McNemar p-values against scipy's binomial test, and the pairing."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from scipy.stats import binomtest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "paired_outcomes.py"
spec = importlib.util.spec_from_file_location("paired_outcomes", SCRIPT)
paired = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paired)


@pytest.mark.parametrize("b,c", [(9, 3), (3, 0), (8, 3), (5, 5), (0, 0), (20, 1)])
def test_mcnemar_matches_the_binomial_test(b, c):
    expected = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert paired.mcnemar_exact(b, c) == pytest.approx(expected, rel=1e-12)


def test_pairs_by_task(tmp_path, capsys, monkeypatch):
    runs = {}
    for name, outs in {"a": ["success", "collision", "collision"], "b": ["success", "success", "timeout"]}.items():
        d = tmp_path / name
        d.mkdir()
        # written in another order than the task ids: pairing must use the ids
        rows = [{"task": t, "outcome": o} for t, o in reversed(list(enumerate(outs)))]
        (d / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
        runs[name] = d
    monkeypatch.setattr("sys.argv", ["paired_outcomes.py", str(runs["a"]), str(runs["b"])])
    paired.main()
    out = capsys.readouterr().out
    assert "collision -> success 1, success -> collision 0" in out and "collision -> timeout   1" in out
