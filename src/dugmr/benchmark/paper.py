"""The paper's Table I (simulation results over its 90 held-out Isaac Sim episodes), for reports.

Read off ``dugm-r-paper.tex`` (``tab:simulation_main``): SR / CR / TR in %, mean successful speed in m/s.
These are the paper's numbers on its own benchmark, not ours: reports label them as such.
"""

from __future__ import annotations

from typing import NamedTuple


class PaperRow(NamedTuple):
    group: str
    method: str
    sr: float  # %
    cr: float  # %
    tr: float  # %
    speed: float  # m/s, mean executed linear velocity over successful episodes


PAPER_TABLE_I: tuple[PaperRow, ...] = (
    PaperRow("External", "DWA", 51.1, 15.6, 33.3, 0.150),
    PaperRow("External", "Nav2 MPPI", 35.6, 3.3, 61.1, 0.114),
    PaperRow("External", "ORCA", 27.8, 65.6, 6.6, 0.125),
    PaperRow("External", "DRL-VO", 38.9, 61.1, 0.0, 0.134),
    PaperRow("External", "OGM-Lagrangian", 58.9, 41.1, 0.0, 0.140),
    PaperRow("Observation", "OGM", 57.8, 41.1, 1.1, 0.149),
    PaperRow("Observation", "OGM-V2", 62.2, 37.8, 0.0, 0.132),
    PaperRow("Observation", "DDGM", 52.2, 47.8, 0.0, 0.136),
    PaperRow("Observation", "DDGM+FI", 54.4, 45.6, 0.0, 0.157),
    PaperRow("Observation", "DUGM", 68.9, 25.6, 5.6, 0.117),
    PaperRow("Recovery", "LiDAR history", 58.9, 41.1, 0.0, 0.162),
    PaperRow("Recovery", "LiDAR history + recovery", 63.3, 33.3, 3.3, 0.163),
    PaperRow("Recovery", "OGM + recovery", 62.2, 32.2, 5.6, 0.148),
    PaperRow("Recovery", "DUGM + recovery", 76.7, 13.3, 10.0, 0.138),
)
