"""Assignment of clusters to tracks from a gated cost matrix, batched.

``cost`` [B, M, K] holds the squared Mahalanobis distance of cluster k from track m, ``inf`` where the pair
is outside the gate (or either slot is empty). Both solvers return ``assign`` [B, M] int64: the cluster of
each track, -1 when none.

* :func:`greedy`: repeatedly takes the cheapest remaining pair in every environment at once (ties go to the
  lowest flat index ``m * K + k``). At most ``min(M, K)`` rounds of a few tensor ops, no per-environment
  loop. Greedy equals the optimum whenever gates do not overlap, which is the common case with a few
  pedestrians per corridor; ``scripts/eval_tracking.py`` measures the difference on the benchmark scenes.
* :func:`hungarian`: the minimum-total-cost assignment among gated pairs (scipy's
  ``linear_sum_assignment``, one call per environment): the reference.
"""

from __future__ import annotations

import numpy as np
import torch

# Stands in for "outside the gate" in the Hungarian solver: larger than any gated cost, small enough that
# sums of a few of them stay finite.
_BIG = 1e12


def greedy(cost: torch.Tensor) -> torch.Tensor:
    """Greedy nearest-pair assignment [B, M] (see the module docstring)."""
    b, m, k = cost.shape
    assign = torch.full((b, m), -1, dtype=torch.int64, device=cost.device)
    if m == 0 or k == 0:
        return assign
    c = cost.clone().reshape(b, m * k)
    rows = torch.arange(b, device=cost.device)
    col_ids = torch.arange(m * k, device=cost.device)
    for _ in range(min(m, k)):
        best, flat = c.min(dim=1)  # [B]
        ok = torch.isfinite(best)
        if not bool(ok.any()):
            break
        ti, ci = flat // k, flat % k
        assign[rows[ok], ti[ok]] = ci[ok]
        # Remove the chosen track's row and cluster's column.
        used = ((col_ids[None] // k) == ti[:, None]) | ((col_ids[None] % k) == ci[:, None])
        c = torch.where(used & ok[:, None], torch.full_like(c, float("inf")), c)
    return assign


def hungarian(cost: torch.Tensor) -> torch.Tensor:
    """Minimum-cost assignment [B, M] among gated pairs (scipy, one environment at a time)."""
    # scipy: optional (extra "hungarian", also in "dev"), needed only here; AssociationConfig checks it is there
    from scipy.optimize import linear_sum_assignment

    b, m, k = cost.shape
    assign = torch.full((b, m), -1, dtype=torch.int64)
    c_np = cost.detach().to(torch.float64).cpu().numpy()
    for i in range(b):
        gated = np.isfinite(c_np[i])
        if not gated.any():
            continue
        rows, cols = linear_sum_assignment(np.where(gated, c_np[i], _BIG))
        for t, j in zip(rows, cols, strict=True):
            if gated[t, j]:
                assign[i, t] = int(j)
    return assign.to(cost.device)


def total_cost(cost: torch.Tensor, assign: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Number of assigned pairs [B] and their summed cost [B] (to compare solvers)."""
    ok = assign >= 0
    if cost.shape[2] == 0:
        return ok.sum(dim=1), torch.zeros(cost.shape[0], dtype=cost.dtype, device=cost.device)
    c = cost.gather(2, assign.clamp_min(0)[..., None])[..., 0]
    return ok.sum(dim=1), torch.where(ok, c, torch.zeros_like(c)).sum(dim=1)
