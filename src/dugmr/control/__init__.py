"""Controllers on one interface (:class:`Controller`): learned policies, the DUGM-R switch, classical baselines."""

from dugmr.control.base import ACTION_KEY, Controller, PolicyController, StopController, robot_config_of
from dugmr.control.dwa import DWAConfig, DWAController
from dugmr.control.factory import CONTROLLERS, make_controller
from dugmr.control.mppi import MPPIConfig, MPPIController
from dugmr.control.orca import ORCAConfig, ORCAController

__all__ = [
    "ACTION_KEY",
    "CONTROLLERS",
    "Controller",
    "DWAConfig",
    "DWAController",
    "MPPIConfig",
    "MPPIController",
    "ORCAConfig",
    "ORCAController",
    "PolicyController",
    "StopController",
    "make_controller",
    "robot_config_of",
]
