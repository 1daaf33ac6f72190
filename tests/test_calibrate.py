"""Threshold calibration: recall, FPR and the warning time W against hand-worked values, the choice against a
brute-force search over a fine threshold grid on synthetic scores, infeasibility reported (never a silent
pick), and the stage end to end on a tiny collection (thresholds.json, figures)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from dugmr.artifacts import load_thresholds
from dugmr.risk.metrics import rates_at, warning_times
from dugmr.stages import calibrate, rvf_collect, rvf_train
from dugmr.stages.calibrate import candidate_table, choose

sys.path.insert(0, str(Path(__file__).parent))
from rvf_util import compose_cfg, make_nominal_checkpoint  # noqa: E402

DT = 0.1

# Two collision episodes with a 3-step window (ttc 3, 2, 1) and five negatives of weight 1 (plus one of weight 2)
SCORE = np.array([0.2, 0.6, 0.9, 0.7, 0.3, 0.8, 0.1, 0.5, 0.65, 0.75, 0.85, 0.55])
LABEL = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0], dtype=bool)
WEIGHT = np.array([1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2], dtype=float)
EPISODE = np.array([0, 0, 0, 1, 1, 1, 0, 2, 2, 3, 3, 4])
TTC = np.array([3, 2, 1, 3, 2, 1, 9, -1, -1, -1, -1, -1])


def test_rates_and_warning_time_by_hand():
    eps = [0.6, 0.75, 0.85, 0.95]
    recall, fpr = rates_at(SCORE, LABEL, WEIGHT, eps)
    np.testing.assert_allclose(recall, [4 / 6, 2 / 6, 1 / 6, 0])  # scores >= eps among 0.2 .6 .9 .7 .3 .8
    np.testing.assert_allclose(fpr, [3 / 7, 2 / 7, 1 / 7, 0])  # weighted: 0.65, 0.75, 0.85 of total weight 7
    w, event = warning_times(SCORE, LABEL, EPISODE, TTC, eps, DT)
    # 0.6: ep 0 first alarm at ttc 2 (0.6), ep 1 at ttc 3 (0.7) -> (0.2 + 0.3) / 2; 0.75: both at ttc 1;
    # 0.85: ep 0 at ttc 1, ep 1 missed (0 s); 0.95: none
    np.testing.assert_allclose(w, [0.25, 0.1, 0.05, 0.0])
    np.testing.assert_allclose(event, [1, 1, 0.5, 0])
    w_ex, _ = warning_times(SCORE, LABEL, EPISODE, TTC, eps, DT, missed="exclude")
    np.testing.assert_allclose(w_ex[:3], [0.25, 0.1, 0.1])
    assert np.isnan(w_ex[3])
    # the alarm at 0.5-score negative of episode 0 (ttc 9, outside the window) is no warning
    w2, _ = warning_times(
        np.r_[SCORE[:6], 0.99], np.r_[LABEL[:6], False], np.r_[EPISODE[:6], 0], np.r_[TTC[:6], 9], [0.95], DT
    )
    assert w2[0] == 0.0


def brute_force(score, label, weight, episode, ttc, eps_grid, min_recall, max_fpr, min_w):
    """The definitions with plain loops; the feasible grid point with the lowest FPR (ties: higher recall)."""
    rows = []
    events = sorted(set(episode[label].tolist()))
    for eps in eps_grid:
        alarm = score >= eps
        recall = weight[label & alarm].sum() / weight[label].sum()
        fpr = weight[~label & alarm].sum() / weight[~label].sum()
        total = 0.0
        for e in events:
            window = label & (episode == e) & alarm
            total += ttc[window].max() * DT if window.any() else 0.0
        rows.append((eps, recall, fpr, total / len(events)))
    ok = [r for r in rows if r[1] >= min_recall and r[2] <= max_fpr and r[3] >= min_w]
    return min(ok, key=lambda r: (r[2], -r[1])) if ok else None


def synthetic(seed: int):
    """40 collision episodes (window H = 10, scores rising towards the collision) and 1,000 negatives."""
    rng = np.random.default_rng(seed)
    h, n_ep = 10, 40
    ttc = np.tile(np.arange(h, 0, -1), n_ep)
    episode = np.repeat(np.arange(n_ep), h)
    pos = np.clip(0.35 + 0.5 * (h - ttc) / h + rng.normal(0, 0.15, ttc.size), 0, 1)
    neg = np.clip(rng.beta(1.2, 6, 1000), 0, 1)
    score = np.round(np.r_[pos, neg], 3)  # ties on purpose
    label = np.r_[np.ones(pos.size, bool), np.zeros(neg.size, bool)]
    weight = np.r_[np.ones(pos.size), np.full(neg.size, 10.0)]
    return score, label, weight, np.r_[episode, n_ep + np.arange(neg.size)], np.r_[ttc, -np.ones(neg.size, int)]


@pytest.mark.parametrize("constraints", [(0.9, 0.25, 0.5), (0.8, 0.25, 0.3), (0.95, 0.5, 0.5)])
def test_the_choice_equals_a_brute_force_search(constraints):
    score, label, weight, episode, ttc = synthetic(0)
    table = candidate_table(score, label, weight, episode, ttc, DT)
    pick = choose(table, *constraints)
    grid = np.unique(score)  # every distinct score: a superset of the candidates
    want = brute_force(score, label, weight, episode, ttc, grid, *constraints)
    assert want is not None and pick["feasible"]
    got = calibrate.row(table, pick["index"])
    assert got["eps"] == pytest.approx(want[0])
    assert (got["recall"], got["fpr"], got["warning_s"]) == pytest.approx(want[1:])
    assert got["recall"] >= constraints[0] and got["fpr"] <= constraints[1] and got["warning_s"] >= constraints[2]


def test_event_level_recall_constrains_the_share_of_warned_collisions():
    score, label, weight, episode, ttc = synthetic(2)
    table = candidate_table(score, label, weight, episode, ttc, DT)
    pick = choose(table, 0.9, 0.25, 0.5, recall_level="event")
    assert pick["feasible"]
    events = np.unique(episode[label])
    best = None
    for eps in np.unique(score):  # brute force: lowest FPR with >= 90 % of collision episodes warned in time
        alarm = score >= eps
        warned = np.mean([(alarm & label & (episode == e)).any() for e in events])
        fpr = weight[~label & alarm].sum() / weight[~label].sum()
        w = np.mean(
            [
                ttc[alarm & label & (episode == e)].max() * DT if (alarm & label & (episode == e)).any() else 0.0
                for e in events
            ]
        )
        if warned >= 0.9 and fpr <= 0.25 and w >= 0.5 and (best is None or fpr < best[1]):
            best = (eps, fpr, warned)
    got = calibrate.row(table, pick["index"])
    assert best is not None and got["fpr"] == pytest.approx(best[1]) and got["event_recall"] >= 0.9
    step = calibrate.row(table, choose(table, 0.9, 0.25, 0.5)["index"])
    assert got["fpr"] <= step["fpr"] and got["eps"] >= step["eps"]  # a looser constraint: a higher threshold
    with pytest.raises(ValueError, match="recall_level"):
        choose(table, 0.9, 0.25, 0.5, recall_level="episode")


def test_infeasible_constraints_are_reported_with_the_closest_candidates():
    score, label, weight, episode, ttc = synthetic(1)
    table = candidate_table(score, label, weight, episode, ttc, DT)
    pick = choose(table, 0.99, 0.001, 0.5)
    assert brute_force(score, label, weight, episode, ttc, np.unique(score), 0.99, 0.001, 0.5) is None
    assert not pick["feasible"] and len(pick["closest"]) == 5
    v = pick["violation"]
    assert v[pick["closest"][0]] == v.min() > 0


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny collection and a one-epoch RVF (seconds)."""
    root = tmp_path_factory.mktemp("cal")
    policy = make_nominal_checkpoint(root / "nominal")
    run_dir = root / "rvf"
    common = ["stage.num_threads=1", "stage.progress=false"]
    rvf_collect.run(
        compose_cfg(
            run_dir,
            "stage=rvf_collect",
            f"stage.policy={policy}",
            "stage.episodes=16",
            "stage.num_envs=4",
            "stage.episodes_per_shard=8",
            "stage.horizon=10",
            "stage.val_fraction=0.5",
            *common,
        )
    )
    rvf_train.run(compose_cfg(run_dir, "stage=rvf_train", "stage.max_epochs=1", "stage.batch_size=64", *common))
    return run_dir


def test_the_stage_picks_the_lowest_fpr_threshold(trained):
    res = calibrate.run(
        compose_cfg(
            trained,
            "stage=calibrate",
            "stage.recall_level=step",
            "stage.min_recall=0",
            "stage.max_fpr=1",
            "stage.min_warning_s=0",
            "stage.num_threads=1",
        )
    )
    out = json.loads((trained / "thresholds.json").read_text())
    assert out["feasible"] and res["feasible"]
    # with no constraint binding: the lowest FPR of all candidates, and among those the highest recall
    lines = (trained / "thresholds_candidates.csv").read_text().splitlines()
    table = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])  # eps, recall, fpr, W, event
    assert lines[0].startswith("eps,recall,fpr") and len(table) == out["n_candidates"]
    lowest = table[table[:, 2] == table[:, 2].min()]
    assert out["chosen"]["fpr"] == pytest.approx(table[:, 2].min(), abs=1e-6)
    assert out["chosen"]["recall"] == pytest.approx(lowest[:, 1].max(), abs=1e-6)
    assert out["eps_return"] == pytest.approx(0.5 * out["eps_on"])
    for name in ("rvf_roc.png", "rvf_pr.png", "rvf_score_ttc.png", "thresholds_candidates.csv"):
        assert (trained / name).stat().st_size > 0, name


def test_the_stage_records_infeasibility_and_picks_nothing(trained, capsys):
    calibrate.run(
        compose_cfg(trained, "stage=calibrate", "stage.max_fpr=0", "stage.min_recall=1", "stage.num_threads=1")
    )
    assert "NO candidate threshold" in capsys.readouterr().out
    out = json.loads((trained / "thresholds.json").read_text())
    assert out["feasible"] is False and out["eps_on"] is None and out["eps_return"] is None and out["closest"]
    with pytest.raises(ValueError, match="feasible"):
        load_thresholds(trained / "thresholds.json")
    calibrate.run(
        compose_cfg(
            trained,
            "stage=calibrate",
            "stage.max_fpr=0",
            "stage.min_recall=1",
            "stage.fallback=closest",
            "stage.num_threads=1",
        )
    )
    out = json.loads((trained / "thresholds.json").read_text())
    assert out["feasible"] is False and out["eps_on"] == out["closest"][0]["eps"]
