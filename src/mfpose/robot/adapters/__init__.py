"""Thin, optional adapters for widely used hardware: Universal Robots (``ur-rtde``), Franka (``franky-control``),
OpenCV and Intel RealSense cameras. None is imported unless chosen; each library is an extra
(``pip install 'mfpose[ur]'``, ``[franka]``, ``[realsense]``)."""

from __future__ import annotations

import importlib

from mfpose.robot.interface import RobotError


def optional_import(module: str, package: str, extra: str):
    """``import module``, or a :class:`RobotError` saying which package to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise RobotError(
            f"this adapter needs the {package} package ({module} does not import): pip install 'mfpose[{extra}]'"
        ) from None
