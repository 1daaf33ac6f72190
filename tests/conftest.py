"""Shared test settings."""

from __future__ import annotations

import os

os.environ.setdefault("WANDB_MODE", "disabled")


def pytest_sessionfinish(session, exitstatus):  # noqa: D103
    # A run that collected nothing must not pass silently (pytest's exit 5 is already non-zero; this also
    # catches a filter that deselects everything).
    if session.testscollected == 0 and exitstatus == 0:
        session.exitstatus = 5
