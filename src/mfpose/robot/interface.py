"""The interface between the collection protocol and hardware: a :class:`Robot` and a :class:`Camera`.

Conventions (those of the dataset, SPEC §3): poses are ``(7,)`` arrays ``x, y, z, qx, qy, qz, qw`` in
metres, in the **robot frame** (the arm's base); the end effector's pose E is the pose of its grasp
point (between the fingertips), z along the approach. Images are RGB ``(H, W, 3)`` uint8. ``K`` is the
OpenCV intrinsic matrix and ``camera_to_robot`` the OpenCV camera frame's pose in the robot frame (a
hand-eye calibration).

A robot is any object with the methods of :class:`Robot` (duck-typed: an implementation imports
nothing of mfpose); :class:`Arm` is a base class for real arms that adds the operator prompts, the
grasp poses and the workspace check, so an adapter only writes ``connect``, ``move``, ``read_pose``
and ``gripper``. Implementations are named by import path, ``package.module:Name``
(:func:`load_driver`), and built as ``Name(config, **options)`` with the ``CollectConfig`` and the
``--robot-option`` / ``--camera-option`` values.
"""

from __future__ import annotations

import ast
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class RobotError(RuntimeError):
    """A robot, camera or driver that cannot do what the protocol needs; the message says why in one sentence."""


@dataclass
class Capture:
    """One camera image: RGB ``(H, W, 3)`` uint8, its time stamp (seconds) and, in simulation only, the
    object's true visible mask ``(H, W)`` bool (written to ``gt_masks/`` for evaluation)."""

    image: np.ndarray
    stamp: float
    mask: np.ndarray | None = None


@runtime_checkable
class Robot(Protocol):
    """An arm that holds the object and presents it to the camera.

    The driver calls, per round: ``start_round(plan, rng)``; ``grasp(plan, ask)``, which holds
    ``plan.grasp`` of ``plan.object`` sitting at its origin pose O and returns D, the end effector's pose
    at rest on the object (``None`` with an empty gripper, for ``noclass``); ``move_to(target)`` and
    ``ee_pose()`` (E) per target; ``release()``; ``end_round()``.
    ``ask(message)`` blocks until the operator confirms. ``rng`` is the round's random stream (a
    simulator draws its noise from it; real arms ignore it).

    Optional attributes the driver uses when present: ``simulated`` (no operator prompts; rounds may run
    in parallel worker processes), ``camera`` (the robot's own :class:`Camera`), ``grasp_names(object)``,
    ``origin_pose(object)``, ``true_object_pose()`` (simulation's truth, label frame), ``sweep(targets,
    hz, speed)`` (continuous mode), ``source`` (``dataset.json``'s ``source``), ``hand_points(object)``
    (points ``(N, 3)`` on the hand in E's frame as it holds the object: ``hand/OBJECT.ply``).
    """

    def start_round(self, plan, rng: np.random.Generator) -> None: ...

    def grasp(self, plan, ask: Callable[[str], None]) -> np.ndarray | None: ...

    def move_to(self, target: np.ndarray) -> bool:
        """Move the end effector to ``target`` ``(7,)`` and wait until it settles; ``False`` if it cannot
        be reached (the target is skipped and counted, as the thesis does with IK failures)."""
        ...

    def ee_pose(self) -> np.ndarray: ...

    def release(self) -> None: ...

    def end_round(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A camera fixed in the robot frame: ``K`` ``(3, 3)``, ``camera_to_robot`` ``(7,)``, ``image_size``
    ``(H, W)``, and ``grab()`` returning a :class:`Capture` (a :class:`RobotError` when it cannot)."""

    K: np.ndarray
    camera_to_robot: np.ndarray
    image_size: tuple[int, int]

    def grab(self) -> Capture: ...

    def close(self) -> None: ...


def load_driver(spec: str, what: str = "--robot") -> type | Callable:
    """The class or factory named ``package.module:Name``; a :class:`RobotError` naming ``spec`` if it
    does not import.

    >>> load_driver("mfpose.robot.interface:Capture").__name__
    'Capture'
    """
    module_name, sep, name = spec.partition(":")
    if not sep or not module_name or not name.isidentifier():
        raise RobotError(f"{what} {spec!r} must be an import path package.module:Name")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise RobotError(f"{what} {spec!r}: module {module_name} does not import ({e})") from None
    if not hasattr(module, name):
        raise RobotError(f"{what} {spec!r}: module {module_name} has no {name}")
    return getattr(module, name)


def parse_options(items: list[str] | None, what: str = "--robot-option") -> dict:
    """``["host=10.0.0.2", "speed=0.2"]`` -> ``{"host": "10.0.0.2", "speed": 0.2}`` (numbers, booleans and
    lists are read as Python literals, anything else stays a string).

    >>> parse_options(["host=10.0.0.2", "speed=0.2", "pin=3"])
    {'host': '10.0.0.2', 'speed': 0.2, 'pin': 3}
    """
    options = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise RobotError(f"{what} {item!r} must be NAME=VALUE")
        try:
            options[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            options[key.strip()] = value.strip()
    return options


def build(factory: Callable, config, options: dict, spec: str, what: str):
    """``factory(config, **options)``, with a wrong option or a failed connection said in one sentence
    (adapters raise their own :class:`RobotError`; other errors are the implementation's to word)."""
    try:
        return factory(config, **options)
    except RobotError:
        raise
    except TypeError as e:
        raise RobotError(f"{what} {spec}: {e}") from None
    except (ConnectionError, TimeoutError) as e:
        raise RobotError(f"{what} {spec} cannot be reached: {e}") from None
