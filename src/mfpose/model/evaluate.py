"""How far a built model is from the true surface: the simulator's parts, or a dataset's CAD model (evaluation only)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfpose.data.dataset import Dataset
from mfpose.model.object_model import ModelError, ObjectModel


@dataclass
class Reference:
    """An object's true surface, for evaluation only: ``meshes`` in its frame (m), with the simulator's
    ``parts`` they came from (``None`` for a dataset's CAD model) and an RGB ``colours`` (uint8) each."""

    meshes: list
    parts: list
    colours: list

    def surface(self, samples: int = 30_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``(points (N, 3), mesh (N,))``: points on the outer surface (each mesh's less what lies inside
        another primitive part) and the mesh each lies on."""
        import trimesh

        areas = np.array([m.area for m in self.meshes])
        rng = np.random.default_rng(seed)
        points = []
        for i, (m, n) in enumerate(zip(self.meshes, rng.multinomial(samples, areas / areas.sum()))):
            pts = np.asarray(trimesh.sample.sample_surface(m, int(n), seed=int(rng.integers(1 << 31)))[0])
            for j, other in enumerate(self.parts):
                if j != i and other is not None and other.shape != "mesh" and len(pts):
                    pts = pts[~_inside_primitive(other, pts)]
            points.append(pts)
        return np.concatenate(points), np.concatenate([np.full(len(p), i) for i, p in enumerate(points)])


def reference(ds: Dataset, object_name: str) -> Reference | None:
    """The true surface of ``object_name``: the simulator's parts, or the CAD model an import stored
    (``dataset.json`` ``objects[name].model``, e.g. ``import bop --models``); ``None`` without either."""
    import trimesh

    from mfpose.geometry import pose_to_matrix

    if ds.info.get("source") == "sim":
        from mfpose.data.sim.scene import mesh_file, object_parts

        parts, meshes = object_parts(object_name), []
        for part in parts:
            if part.shape == "mesh":
                m = trimesh.load(mesh_file(part), force="mesh", process=False)
            elif part.shape == "box":
                m = trimesh.creation.box(extents=2 * np.asarray(part.size))
            else:
                m = trimesh.creation.cylinder(radius=part.size[0], height=part.size[1], sections=64)
            m.apply_transform(pose_to_matrix(np.array([*part.pos, *part.q], dtype=np.float64)))
            meshes.append(m)
        return Reference(meshes, parts, [np.asarray(p.rgba[:3]) * 255 for p in parts])
    info = ds.info.get("objects", {}).get(object_name, {})
    if not isinstance(info, dict) or not info.get("model"):
        return None
    path = (ds.root / info["model"]).resolve()
    if not path.is_relative_to(ds.root.resolve()) or not path.is_file():
        raise ModelError(
            f"{ds.root / 'dataset.json'}: the model of {object_name} ({info['model']}) is not a file of the dataset"
        )
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # noqa: BLE001  (trimesh's loaders raise many kinds)
        raise ModelError(f"{path}: not a readable mesh ({type(e).__name__})") from None
    mesh.apply_scale(float(info.get("model_scale", 1.0)))
    return Reference([mesh], [None], [np.array([150, 150, 150])])


def _inside_primitive(part, points: np.ndarray) -> np.ndarray:
    """Points strictly inside a box or cylinder :class:`~mfpose.data.sim.scene.Part`."""
    from mfpose.geometry import quat_to_matrix

    local = (points - np.asarray(part.pos)) @ quat_to_matrix(np.asarray(part.q, dtype=np.float64))
    eps = 1e-6
    if part.shape == "box":
        return np.all(np.abs(local) < np.asarray(part.size) - eps, axis=1)
    radius, length = part.size
    return (np.hypot(local[:, 0], local[:, 1]) < radius - eps) & (np.abs(local[:, 2]) < length / 2 - eps)


def compare_to_reference(model: ObjectModel, truth: Reference, voxel_mm: float, samples: int = 30_000) -> dict:
    """Surface distances (mm) both ways between ``model`` and the true surface, their mean
    (``chamfer_mm``), and the IoU of the two solids on a grid of ``voxel_mm`` cubes."""
    import trimesh
    from scipy.spatial import cKDTree

    points, _ = truth.surface(samples)
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    built = np.asarray(trimesh.sample.sample_surface(mesh, samples, seed=0)[0])
    to_truth = cKDTree(points).query(built)[0] * 1000  # accuracy: is what we built there?
    to_model = cKDTree(built).query(points)[0] * 1000  # completeness: sides never seen cannot be carved
    return {
        "model_to_mesh_mm": round(float(to_truth.mean()), 2),
        "mesh_to_model_mm": round(float(to_model.mean()), 2),
        "chamfer_mm": round(float((to_truth.mean() + to_model.mean()) / 2), 2),
        "model_to_mesh_median_mm": round(float(np.median(to_truth)), 2),
        "mesh_to_model_median_mm": round(float(np.median(to_model)), 2),
        "voxel_iou": round(_solid_iou(mesh, truth.meshes, voxel_mm / 1000), 4),
    }


def _solid_iou(mesh, parts: list, pitch: float) -> float:
    """IoU of the solid bounded by ``mesh`` and the union of the solid ``parts`` (each voxelised at
    ``pitch`` m and filled; an open cup stays open) on the grid of ``pitch`` cubes."""
    import trimesh

    low, high = trimesh.util.concatenate([mesh, *parts]).bounds
    axes = [np.arange(low[i] + pitch / 2, high[i], pitch) for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    inside_truth = np.zeros(len(centres), bool)
    for part in parts:
        inside_truth |= part.voxelized(pitch=pitch).fill().is_filled(centres)
    inside_model = mesh.voxelized(pitch=pitch).fill().is_filled(centres)
    union = (inside_truth | inside_model).sum()
    return float((inside_truth & inside_model).sum() / union) if union else 0.0
