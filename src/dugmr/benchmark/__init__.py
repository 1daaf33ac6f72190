"""The held-out benchmark: episode metrics, their summary and the paper's Table I (docs/benchmark.md).

The evaluation loop itself is the stage ``dugmr stage=evaluate`` (:mod:`dugmr.stages.evaluate`); the
table is rendered by :mod:`dugmr.benchmark.report` for ``dugmr stage=report``. Also here: the tracker's
quality against ground truth (:mod:`dugmr.benchmark.tracking`, ``scripts/eval_tracking.py``).
"""

from dugmr.benchmark.metrics import OUTCOMES, EpisodeMetrics, summarize, wilson_interval
from dugmr.benchmark.paper import PAPER_TABLE_I, PaperRow

__all__ = ["OUTCOMES", "PAPER_TABLE_I", "EpisodeMetrics", "PaperRow", "summarize", "wilson_interval"]
