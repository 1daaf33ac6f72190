"""Controllers on one interface (:class:`Controller`): learned policies, the DUGM-R switch, classical baselines."""

from dugmr.control.base import ACTION_KEY, Controller, PolicyController, StopController

__all__ = ["ACTION_KEY", "Controller", "PolicyController", "StopController"]
