"""Weighted loss and metrics of the RVF. Every metric takes per-sample ``weights``: the sampling weights of
the stored dataset (1 for a kept positive, 1/f for a kept negative when a fraction f of negatives is kept),
so a metric on the subsampled set estimates the same metric on all steps (docs/risk.md).

Conventions: an alarm at threshold eps is ``score >= eps``; recall = weighted fraction of positive steps
with an alarm (step level), FPR = weighted fraction of negative steps with an alarm.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F


def pos_weight_from(labels: torch.Tensor, weights: torch.Tensor) -> float:
    """Class weight of the positives: (weighted negatives) / (weighted positives) of a training set.

    With it the positives and the negatives carry the same total weight in the loss; with the sampling
    weights inside, the ratio is the class ratio of all steps, not of the subsampled set.
    """
    y = labels.to(torch.bool).reshape(-1)
    w = weights.to(torch.float64).reshape(-1)
    pos, neg = float(w[y].sum()), float(w[~y].sum())
    if pos <= 0:
        raise ValueError("the training set has no positive step: no class weight (collect more episodes)")
    return neg / pos


def weighted_bce(
    logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor | None = None, pos_weight: float = 1.0
) -> torch.Tensor:
    """Class-weighted BCE on logits, averaged with the sampling weights:

        L = sum_i w_i * -(p * y_i * log s(z_i) + (1 - y_i) * log(1 - s(z_i))) / sum_i w_i

    with ``p = pos_weight`` and ``s`` the sigmoid (computed stably through ``log s(z) = -softplus(-z)``).
    """
    z = logits.reshape(-1).float()
    y = labels.reshape(-1).float()
    w = torch.ones_like(z) if weights is None else weights.reshape(-1).float()
    pw = torch.as_tensor(float(pos_weight), dtype=z.dtype, device=z.device)
    per = F.binary_cross_entropy_with_logits(z, y, reduction="none", pos_weight=pw)
    return (w * per).sum() / w.sum().clamp(min=1e-12)


def _arrays(scores, labels, weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.asarray(torch.as_tensor(scores).detach().cpu().double().reshape(-1))
    y = np.asarray(torch.as_tensor(labels).detach().cpu().bool().reshape(-1))
    w = np.ones_like(s) if weights is None else np.asarray(torch.as_tensor(weights).detach().cpu().double().reshape(-1))
    if not (s.shape == y.shape == w.shape):
        raise ValueError(f"scores {s.shape}, labels {y.shape} and weights {w.shape} differ in length")
    return s, y, w


def roc_curve(scores, labels, weights=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted ROC: (fpr, tpr, thresholds), thresholds descending over the distinct scores, from (0, 0)."""
    s, y, w = _arrays(scores, labels, weights)
    order = np.argsort(-s, kind="stable")
    s, y, w = s[order], y[order], w[order]
    tp = np.cumsum(w * y)
    fp = np.cumsum(w * ~y)
    last = np.r_[np.nonzero(np.diff(s))[0], s.size - 1]  # last index of each distinct score
    p, n = tp[-1] if s.size else 0.0, fp[-1] if s.size else 0.0
    tpr = np.r_[0.0, tp[last] / p] if p > 0 else np.full(last.size + 1, np.nan)
    fpr = np.r_[0.0, fp[last] / n] if n > 0 else np.full(last.size + 1, np.nan)
    return fpr, tpr, np.r_[np.inf, s[last]]


def auroc(scores, labels, weights=None) -> float:
    """Weighted area under the ROC (trapezoids): P(score of a positive > score of a negative) + 0.5 P(tie),
    positives and negatives drawn with probability proportional to their weights."""
    fpr, tpr, _ = roc_curve(scores, labels, weights)
    if np.isnan(tpr).any() or np.isnan(fpr).any():
        return float("nan")
    return float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2))  # trapezoids


def average_precision(scores, labels, weights=None) -> float:
    """Weighted AUPRC as average precision: sum_k (R_k - R_{k-1}) P_k over the distinct thresholds."""
    s, y, w = _arrays(scores, labels, weights)
    order = np.argsort(-s, kind="stable")
    s, y, w = s[order], y[order], w[order]
    tp = np.cumsum(w * y)
    fp = np.cumsum(w * ~y)
    last = np.r_[np.nonzero(np.diff(s))[0], s.size - 1]
    if s.size == 0 or tp[-1] <= 0:
        return float("nan")
    recall = tp[last] / tp[-1]
    precision = tp[last] / np.maximum(tp[last] + fp[last], 1e-300)
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def brier(probs, labels, weights=None) -> float:
    """Weighted mean squared error of the score (read as a probability) against the label."""
    s, y, w = _arrays(probs, labels, weights)
    return float(np.sum(w * (s - y) ** 2) / np.sum(w))


def rates_at(scores, labels, weights, thresholds: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(recall, FPR) of the alarm ``score >= eps`` for each threshold eps (weighted, step level)."""
    s, y, w = _arrays(scores, labels, weights)
    eps = np.asarray(thresholds, dtype=np.float64).reshape(-1)

    def above(mask: np.ndarray) -> np.ndarray:  # weighted count of the masked samples with score >= eps
        ss, ww = s[mask], w[mask]
        order = np.argsort(ss)
        ss, cum = ss[order], np.r_[0.0, np.cumsum(ww[order])]
        k = np.searchsorted(ss, eps, side="left")  # samples below eps
        return cum[-1] - cum[k]

    p, n = w[y].sum(), w[~y].sum()
    recall = above(y) / p if p > 0 else np.full(eps.shape, np.nan)
    fpr = above(~y) / n if n > 0 else np.full(eps.shape, np.nan)
    return recall, fpr


def warning_times(
    scores, labels, episode, ttc, thresholds: Sequence[float] | np.ndarray, dt: float, missed: str = "zero"
) -> tuple[np.ndarray, np.ndarray]:
    """(mean warning time W in s, event recall) at each threshold, over the collision episodes.

    For a collision episode e (one with positive steps: the last H observations before its collision) and a
    threshold eps, the first alarm inside the window is the earliest positive step t with score >= eps; its
    warning time is ``(T_e - t) dt`` = ``ttc * dt`` (from the observation that raised the alarm to the state
    in collision). W is the mean over collision episodes; an episode without an alarm in the window counts
    as 0 s (``missed="zero"``, the default) or is left out (``missed="exclude"``). Event recall is the
    fraction of collision episodes with an alarm in the window. Alarms before the window are false
    positives (they count in the FPR), not warnings.
    """
    s, y, _ = _arrays(scores, labels, None)
    ep = np.asarray(torch.as_tensor(episode).cpu().long().reshape(-1))[y]
    tt = np.asarray(torch.as_tensor(ttc).cpu().double().reshape(-1))[y]
    s = s[y]
    eps = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    total = np.zeros(eps.shape)
    hits = np.zeros(eps.shape)
    if ep.size == 0:
        return np.full(eps.shape, np.nan), np.full(eps.shape, np.nan)
    order = np.lexsort((-tt, ep))  # by episode, then earliest step (largest ttc) first
    ep, tt, s = ep[order], tt[order], s[order]
    starts = np.r_[0, np.nonzero(np.diff(ep))[0] + 1, ep.size]
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        run_max = np.maximum.accumulate(s[a:b])  # nondecreasing: the first index with run_max >= eps alarms first
        k = np.searchsorted(run_max, eps, side="left")
        found = k < (b - a)
        total += np.where(found, tt[a:b][np.minimum(k, b - a - 1)] * dt, 0.0)
        hits += found
    events = len(starts) - 1
    if missed == "zero":
        w = total / events
    elif missed == "exclude":
        w = np.where(hits > 0, total / np.maximum(hits, 1), np.nan)
    else:
        raise ValueError(f"missed={missed!r}; expected 'zero' or 'exclude'")
    return w, hits / events
