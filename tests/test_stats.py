"""benchmark/stats.py: intervals over evaluation seeds and paired tests, against scipy and hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binomtest, permutation_test

from dugmr.benchmark import stats
from dugmr.benchmark.metrics import summarize, wilson_interval


def _recs(outcomes_by_task: dict[int, list[str]]) -> list[dict]:
    """Records of tasks x seeds: ``outcomes_by_task[t][s]`` is task t's outcome under seed s."""
    return [
        {"task": t, "eval_seed": s, "outcome": o, "mean_speed_mps": 0.2, "time_s": 9.0, "path_length_m": 2.0,
         "min_clearance_m": 0.3, "steps": 90}
        for t, outs in outcomes_by_task.items()
        for s, o in enumerate(outs)
    ]


@pytest.mark.parametrize("b,c", [(9, 3), (3, 0), (8, 3), (5, 5), (0, 0), (20, 1)])
def test_mcnemar_matches_the_binomial_test(b, c):
    expected = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert stats.mcnemar_exact(b, c) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sign_flip_matches_scipys_exact_paired_permutation_test(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 2, size=12).astype(float)
    y = rng.integers(0, 2, size=12).astype(float) * 0.5 + rng.integers(0, 2, size=12) * 0.5
    res = permutation_test(
        (y, x), lambda a, b: np.mean(a - b), permutation_type="samples", n_resamples=np.inf, alternative="two-sided"
    )
    assert stats.paired_sign_flip(list(y - x)) == pytest.approx(res.pvalue, rel=1e-9)


def test_sign_flip_by_hand_and_monte_carlo_agrees_with_exact():
    # 3 tasks, all +1: 2 of the 8 sign patterns reach |sum| = 3 -> p = 0.25
    assert stats.paired_sign_flip([1.0, 1.0, 1.0]) == pytest.approx(0.25)
    assert stats.paired_sign_flip([0.0, 0.0]) == 1.0
    d = list(np.random.default_rng(3).normal(0.3, 1.0, size=16))
    exact = stats.paired_sign_flip(d)  # 16 non-zero: enumerated
    mc = stats.paired_sign_flip([*d, 0.0], draws=200_000)  # a zero changes nothing; force Monte Carlo with 17
    d17 = [*d, 1e-9]
    assert stats.paired_sign_flip(d17, draws=200_000) == pytest.approx(exact, abs=0.01)
    assert mc == exact  # the zero difference is dropped, so this is still the exact test


def test_cluster_interval_ignores_copies_of_a_task_but_wilson_would_not():
    """Seeds that repeat a task's outcome exactly add no information: the task-cluster interval of 3 identical
    seeds equals that of 1 seed (same resampling draws), while treating 3x the episodes as independent
    (Wilson) would narrow it by about sqrt(3)."""
    base = {t: ["success" if t % 3 else "collision"] for t in range(30)}
    tripled = {t: o * 3 for t, o in base.items()}
    one = stats.cluster_bootstrap_ci(_recs(base), stats.outcome_indicator("success"))
    three = stats.cluster_bootstrap_ci(_recs(tripled), stats.outcome_indicator("success"))
    assert one == three
    w1, w3 = wilson_interval(20, 30), wilson_interval(60, 90)
    assert (w3[1] - w3[0]) < 0.65 * (w1[1] - w1[0])
    # and the cluster interval of one seed is close to Wilson's (both ~ +-0.17 around 2/3)
    assert one[0] == pytest.approx(w1[0], abs=0.05) and one[1] == pytest.approx(w1[1], abs=0.05)


def test_cluster_interval_edge_cases():
    all_success = _recs({0: ["success"] * 3, 1: ["success"]})
    assert stats.cluster_bootstrap_ci(all_success, stats.outcome_indicator("success")) == [1.0, 1.0]
    assert stats.cluster_bootstrap_ci(_recs({0: ["timeout"]}), stats.success_speed) is None


def test_seed_spread_by_hand():
    recs = _recs({0: ["success", "collision", "success"], 1: ["success", "success", "collision"]})
    sp = stats.seed_spread(recs, "success")
    assert sp["per_seed"] == {"0": 1.0, "1": 0.5, "2": 0.5}
    assert sp["mean"] == pytest.approx(2 / 3) and sp["min"] == 0.5 and sp["max"] == 1.0
    assert sp["std"] == pytest.approx(math.sqrt(((1 / 3) ** 2 + 2 * (1 / 6) ** 2) / 2))
    s = summarize(recs)
    assert s["seeds"] == [0, 1, 2] and s["ci_method"].startswith("task-cluster")
    assert s["seed_spread"]["success"] == sp


def test_paired_comparison_pairs_by_task_and_seed():
    a = _recs({0: ["collision", "collision"], 1: ["success", "success"], 2: ["collision", "success"]})
    b = _recs({0: ["success", "success"], 1: ["success", "success"], 2: ["success", "success"]})
    b = list(reversed(b))  # order must not matter
    c = stats.paired_comparison(a, b, "success")
    assert c["pairs"] == 6 and c["tasks"] == 3 and c["unpaired"] == 0
    assert c["only_a"] == 0 and c["only_b"] == 3
    assert c["rate_a"] == pytest.approx(0.5) and c["rate_b"] == 1.0 and c["difference"] == pytest.approx(0.5)
    assert c["mcnemar_p"] == pytest.approx(binomtest(0, 3, 0.5).pvalue)
    # per task differences 1, 0, 0.5: two non-zero, 4 patterns, 1 pair (++/--) reaches 1.5 -> p = 0.5
    assert c["sign_flip_p"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="share no"):
        stats.paired_comparison(a, [{"task": 9, "eval_seed": 0, "outcome": "success"}], "success")
