"""The self-built object model: carved from posed masks, coloured from the images, saved as PLY + a card.

``MODEL/mesh.ply`` (marching-cubes surface, vertex colours), ``MODEL/points.ply`` (its vertices with
normals and colours), ``MODEL/model.json`` (the card: extent, diameter, voxels, views, seconds, and the
config it was built with). Coordinates are metres in the object's frame (the label's).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfpose.config import ModelConfig
from mfpose.io import atomic_write, read_json_object, write_json
from mfpose.model.carve import View, carve
from mfpose.model.render import depth_map, visible

CARD = "model.json"
MESH = "mesh.ply"
POINTS = "points.ply"


class ModelError(ValueError):
    """A model that cannot be built or read; the message names the file and the problem."""


@dataclass
class ObjectModel:
    """A coloured surface: ``vertices`` (V, 3) m, ``faces`` (F, 3) int, ``normals`` (V, 3) unit, outward,
    ``colours`` (V, 3) uint8, and its ``card`` (dict)."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colours: np.ndarray
    card: dict = field(default_factory=dict)

    @property
    def diameter(self) -> float:
        """The largest distance between two surface points (m)."""
        from scipy.spatial import ConvexHull
        from scipy.spatial.distance import pdist

        hull = self.vertices[ConvexHull(self.vertices).vertices]
        return float(pdist(hull).max())

    @classmethod
    def build(cls, views: list[View], cfg: ModelConfig, log=None) -> ObjectModel:
        """Carve, mesh and colour the object from ``views`` (poses in the camera, masks, images)."""
        from skimage.measure import marching_cubes

        t0 = time.time()
        try:
            grid, fraction = carve(
                views,
                cfg.voxel_mm / 1000,
                cfg.vote,
                cfg.min_views,
                cfg.search_half_extent_m,
                direction_kernel_deg=cfg.direction_kernel_deg,
                grasp_threshold=cfg.grasp_vote or None,
                grasp_floor=cfg.grasp_floor,
                hand_radius=cfg.hand_radius_m,
            )
        except ValueError as e:
            raise ModelError(str(e)) from None
        padded = np.pad(fraction, 1)  # a closed surface where the object touches the grid's edge
        if padded.max() < cfg.vote:
            raise ModelError(f"no voxel is inside {cfg.vote:.0%} of the masks that see it; the masks do not agree")
        # the vote rises inwards; "ascent" orients the faces (and skimage's normals) outwards then
        verts, faces, normals, _ = marching_cubes(
            padded, level=min(cfg.vote, 1 - 1e-6), spacing=(grid.voxel,) * 3, gradient_direction="ascent"
        )
        verts = verts + grid.origin - grid.voxel  # index space (one voxel of padding) -> object frame
        colours, coloured = surface_colours(verts, normals, views, cfg)
        model = cls(verts, faces.astype(np.int64), normals, colours)
        model.card = {
            "extent_m": (verts.max(0) - verts.min(0)).round(4).tolist(),
            "diameter_m": round(model.diameter, 4),
            "voxel_mm": cfg.voxel_mm,
            "voxels": list(grid.shape),
            "occupied_voxels": int((fraction >= cfg.vote).sum()),
            "vertices": len(verts),
            "faces": len(faces),
            "views": len(views),
            "coloured_vertices": round(float(coloured.mean()), 4),
            "seconds": round(time.time() - t0, 2),
            "config": cfg.to_json(),
        }
        if log:
            log(f"model: {len(verts)} vertices from {len(views)} views in {model.card['seconds']:.1f} s")
        return model

    def save(self, folder: Path | str) -> Path:
        """Write the mesh, the point cloud and the card to ``folder``; returns the card's path."""
        import trimesh

        folder = Path(folder)
        mesh = trimesh.Trimesh(
            self.vertices, self.faces, vertex_normals=self.normals, vertex_colors=self.colours, process=False
        )
        cloud = trimesh.PointCloud(self.vertices, colors=self.colours)
        atomic_write(folder / MESH, lambda p: p.write_bytes(mesh.export(file_type="ply")))
        atomic_write(folder / POINTS, lambda p: p.write_bytes(_points_ply(cloud, self.normals)))
        return write_json(folder / CARD, self.card)

    @classmethod
    def load(cls, folder: Path | str) -> ObjectModel:
        """The model in ``folder`` (``mesh.ply`` + ``model.json``); a :class:`ModelError` names what is wrong."""
        import trimesh

        folder = Path(folder)
        card = read_json_object(folder / CARD, ModelError, missing="no object model here (mfpose model build)")
        snap = card.get("snap")
        if snap is not None and not (
            isinstance(snap, dict)
            and all(type(snap.get(k)) is int for k in ("iterations", "band_px"))
            and snap["iterations"] >= 0
            and snap["band_px"] >= 1
        ):
            raise ModelError(f'{folder / CARD}: its \'snap\' is not {{"iterations": N >= 0, "band_px": P >= 1}}')
        path = folder / MESH
        if not path.is_file():
            raise ModelError(f"{path}: the model's mesh is missing")
        try:
            mesh = trimesh.load(path, file_type="ply", process=False, force="mesh")
            vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
            colours = np.asarray(mesh.visual.vertex_colors, np.uint8)[:, :3]
            normals = np.asarray(mesh.vertex_normals, np.float64)
        except Exception as e:  # noqa: BLE001  (trimesh and its PLY parser raise many kinds)
            raise ModelError(f"{path}: not a readable PLY mesh ({type(e).__name__})") from None
        if not len(vertices) or not len(faces) or len(colours) != len(vertices):
            raise ModelError(f"{path}: not an object model mesh (no faces or no vertex colours)")
        return cls(vertices, faces, normals, colours, card)


def surface_colours(
    verts: np.ndarray, normals: np.ndarray, views: list[View], cfg: ModelConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``(colours (V, 3) uint8, coloured (V,) bool)``: per vertex, the median colour over the views in
    which it is visible (in front of the surface's depth there, facing the camera, inside the mask).
    Vertices seen by no view get the median of all colours."""
    samples, seen_in = [], []
    tolerance = 1.5 * cfg.voxel_mm / 1000
    for view in views:
        if view.image is None:
            continue
        depth = depth_map(verts, view.K, view.pose, view.mask.shape)
        u, v, seen = visible(verts, normals, view.K, view.pose, depth, tolerance)
        samples.append(view.image[v, u].astype(np.float32))
        seen_in.append(seen & view.mask[v, u])
    if not samples:
        return np.full((len(verts), 3), 128, np.uint8), np.zeros(len(verts), bool)
    stack, seen = np.stack(samples), np.stack(seen_in)  # (views, V, 3), (views, V)
    stack[~seen] = np.nan
    coloured = seen.any(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: vertices no view sees
        colours = np.nanmedian(stack, axis=0)
    fill = np.nanmedian(colours[coloured], axis=0) if coloured.any() else np.full(3, 128.0)
    colours[~coloured] = fill
    return np.clip(np.round(colours), 0, 255).astype(np.uint8), coloured


def _points_ply(cloud, normals: np.ndarray) -> bytes:
    """A binary PLY of the point cloud with ``nx ny nz`` and colours (trimesh's PointCloud writes no normals)."""
    import trimesh

    mesh = trimesh.Trimesh(
        cloud.vertices, np.zeros((0, 3), np.int64), vertex_normals=normals, vertex_colors=cloud.colors, process=False
    )
    return mesh.export(file_type="ply", include_attributes=True)
