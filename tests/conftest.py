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


def _thread_counts() -> tuple[int, int | None]:
    import torch

    try:
        import numba
    except ImportError:  # pragma: no cover
        return torch.get_num_threads(), None
    return torch.get_num_threads(), numba.get_num_threads()


# The counts a test run starts with, taken before any test or module fixture runs a stage.
_SESSION_THREADS = _thread_counts()


@pytest.fixture(autouse=True)
def _restore_thread_counts():
    """Each test starts with the session's torch and numba thread counts: stages set them process-wide
    (``stage.num_threads``, dugmr/threads.py), also from module-scoped fixtures, and a later test (the tracker
    overlap needs 2 numba threads) must not inherit an earlier one's choice."""
    _set_thread_counts(*_SESSION_THREADS)
    yield
    _set_thread_counts(*_SESSION_THREADS)


def _set_thread_counts(n_torch: int, n_numba: int | None) -> None:
    import torch

    if torch.get_num_threads() != n_torch:
        torch.set_num_threads(n_torch)
    if n_numba is not None:
        import numba

        if numba.get_num_threads() != n_numba:
            numba.set_num_threads(n_numba)
