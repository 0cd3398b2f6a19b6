"""Collection on a robot: the :class:`Robot` / :class:`Camera` interface (:mod:`.interface`), the thesis'
protocol driver (:mod:`.protocol`), real-arm and camera adapters (:mod:`.arm`, :mod:`.adapters`) and
the plan for users with their own motion stack (:mod:`.plan`). The PyBullet simulation is one robot:
:class:`mfpose.data.sim.SimRobot`.
"""

from __future__ import annotations

from pathlib import Path

from mfpose.config import CollectConfig
from mfpose.robot.interface import Camera, Capture, Robot, RobotError, load_driver, parse_options
from mfpose.robot.protocol import Hardware, Workspace, collect, collection_summary

__all__ = [
    "Camera",
    "Capture",
    "Hardware",
    "Robot",
    "RobotError",
    "Workspace",
    "collect",
    "collect_sim",
    "collection_summary",
    "load_driver",
    "parse_options",
]


def collect_sim(cfg: CollectConfig, out: Path, workers: int | None = None, show_progress: bool = True):
    """``mfpose collect sim``: the protocol on :class:`mfpose.data.sim.SimRobot`; returns the dataset."""
    from mfpose.data.sim import SimRobot

    return collect(cfg, out, Hardware(SimRobot, {}, robot_spec="mfpose.data.sim:SimRobot"), workers, show_progress)
