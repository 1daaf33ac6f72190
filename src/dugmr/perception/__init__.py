"""Perception from the scan alone: LiDAR clustering, gated association and constant-velocity Kalman tracking.

See ``docs/tracking.md``. Entry points: :class:`Tracker` (TorchRL transform), :class:`TrackerCore` (the same
without TorchRL), :class:`TrackerConfig`.
"""

from __future__ import annotations

from dugmr.perception.config import AssociationConfig, ClusterConfig, KalmanConfig, TrackerConfig, tracker_config
from dugmr.perception.transform import Tracker, TrackerCore

__all__ = [
    "AssociationConfig",
    "ClusterConfig",
    "KalmanConfig",
    "Tracker",
    "TrackerConfig",
    "TrackerCore",
    "tracker_config",
]
