"""Pictures of a model: a turntable contact sheet of its renders (beside the simulator's object)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.geometry import matrix_to_quat
from mfpose.io import write_image
from mfpose.model.evaluate import Reference
from mfpose.model.object_model import ObjectModel
from mfpose.model.render import render_points


def look_at(eye: np.ndarray) -> np.ndarray:
    """The pose ``(7,)`` of the object's frame in an OpenCV camera at ``eye`` (3,) looking at its origin,
    the object's +z up in the picture."""
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([1.0, 0, 0])
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])  # rows: the camera's axes in the object's frame
    return np.concatenate([-R @ eye, matrix_to_quat(R)])


def turntable(
    points: np.ndarray, colours: np.ndarray, radius: float, views: int = 8, size: int = 160, elevation_deg: float = 25.0
) -> list[np.ndarray]:
    """``views`` renders of ``points`` / ``colours`` around the z axis, the object filling the picture."""
    distance = 3.0 * radius
    f = size / 2 / (1.1 * radius / distance)
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    el = np.radians(elevation_deg)
    out = []
    for az in np.linspace(0, 2 * np.pi, views, endpoint=False):
        eye = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append(render_points(points, colours, K, look_at(eye), (size, size)))
    return out


def write_turntable(model: ObjectModel, path: Path, truth: Reference | None = None) -> Path:
    """A sheet of the model's renders from 8 sides; with ``truth`` a second row shows the true object
    (the simulator's, or a CAD model) from the same sides."""
    radius = float(np.linalg.norm(model.vertices, axis=1).max())
    rows = [turntable(model.vertices, model.colours, radius)]
    if truth is not None:
        points, mesh = truth.surface(samples=60_000)
        rows.append(turntable(points, np.stack(truth.colours)[mesh].astype(np.uint8), radius))
    sheet = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    return write_image(path, sheet)
