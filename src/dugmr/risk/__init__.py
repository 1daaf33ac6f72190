"""Risk Value Function (RVF) pieces shared by the ``rvf_collect``, ``rvf_train`` and ``calibrate`` stages.

    labels   finite-horizon collision labels G_t (paper, Eq. risk-finite-horizon-return) and time to collision
    dataset  sharded memory-mapped storage of nominal rollouts: writer with a manifest, reader, split
    metrics  weighted BCE, weighted ROC / AUROC / average precision / Brier, threshold tables, warning time

See docs/risk.md.
"""

from dugmr.risk.labels import episode_labels, finite_horizon_labels
from dugmr.risk.metrics import (
    auroc,
    average_precision,
    brier,
    rates_at,
    roc_curve,
    warning_times,
    weighted_bce,
)

__all__ = [
    "auroc",
    "average_precision",
    "brier",
    "episode_labels",
    "finite_horizon_labels",
    "rates_at",
    "roc_curve",
    "warning_times",
    "weighted_bce",
]
