"""Render-and-compare refinement of a pose against a frame with the self-built object model (SPEC §13 ``refine/``)."""

from mfpose.refine.refiner import Refiner, along_ray
from mfpose.refine.render_compare import PoseRefiner, Refined, refine_pose, silhouette_iou

__all__ = ["Refiner", "PoseRefiner", "refine_pose", "Refined", "silhouette_iou", "along_ray"]
