"""Shared test settings."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("WANDB_MODE", "disabled")


def pytest_sessionfinish(session, exitstatus):  # noqa: D103
    # A run that collected nothing must not pass silently (pytest's exit 5 is already non-zero; this also
    # catches a filter that deselects everything).
    if session.testscollected == 0 and exitstatus == 0:
        session.exitstatus = 5


@pytest.fixture(autouse=True)
def _restore_thread_counts():
    """Each test starts with the session's torch and numba thread counts: stages set them process-wide
    (``stage.num_threads``, dugmr/threads.py), and a later test (the tracker overlap needs 2 numba threads)
    must not inherit an earlier one's choice."""
    import torch

    try:
        import numba
    except ImportError:  # pragma: no cover
        numba = None
    before = torch.get_num_threads(), (numba.get_num_threads() if numba else None)
    yield
    if torch.get_num_threads() != before[0]:
        torch.set_num_threads(before[0])
    if numba is not None and numba.get_num_threads() != before[1]:
        numba.set_num_threads(before[1])
