"""Render-and-compare refinement of a pose against a frame with the self-built object model (SPEC §13 ``refine/``)."""

from mfpose.refine.render_compare import Refined, refine_pose, silhouette_iou

__all__ = ["refine_pose", "Refined", "silhouette_iou"]
