"""Refinement of one object from several starts: the given pose and the retrieved training views' poses.

``Refiner.load(MODEL)`` reads an object model folder (``mfpose model build``) and its retrieval index;
``refiner.refine(image, mask, K, pose)`` refines ``pose`` (the Regressor's, in the camera), with
``cfg.mask_start`` also that pose moved onto the mask, and, when
``retrieve``, as many starts as ``cfg.retrieval`` from the training views that look most like the frame,
each turned so that it is seen along the ray of ``pose``'s position (of the mask start's, moved onto the
mask, when there is one); the start whose refined pose
explains the frame best wins: by :func:`score` (silhouette IoU and colour agreement), or, with
``cfg.pick = "features"`` and the model's training-view features, by :class:`~mfpose.refine.agreement.ViewAgreement`
(the frame's features where the model's points land against the training views'). ``confidence``
maps its IoU to [0, 1] with 0.5 at ``cfg.lost_iou``, the tracker's lost threshold.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mfpose.config import RefineConfig
from mfpose.data.masks import largest_region
from mfpose.geometry import quat_multiply, rotvec_to_quat
from mfpose.model.object_model import ModelError, ObjectModel
from mfpose.model.retrieval import BANK, DESCRIPTOR, RetrievalBank
from mfpose.model.snap import snap_mask
from mfpose.model.view_features import FILE as VIEW_FEATURES
from mfpose.model.view_features import ViewFeatures
from mfpose.refine.agreement import ViewAgreement
from mfpose.refine.render_compare import PoseRefiner, Refined


def along_ray(view_pose: np.ndarray, position: np.ndarray) -> np.ndarray:
    """A start with ``view_pose``'s look, at ``position`` (3,): its rotation turned by the rotation that takes
    its own viewing ray onto ``position``'s, so that the camera sees the object from the same side."""
    a, b = view_pose[:3] / np.linalg.norm(view_pose[:3]), position / np.linalg.norm(position)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    turn = axis / s * np.arctan2(s, np.dot(a, b)) if s > 1e-12 else np.zeros(3)  # a rotation vector
    return np.concatenate([position, quat_multiply(rotvec_to_quat(turn), view_pose[3:])])


def mask_start(
    model: ObjectModel, pose: np.ndarray, K: np.ndarray, mask: np.ndarray, max_depth_ratio: float = np.inf
) -> np.ndarray | None:
    """``pose`` moved onto the largest region of ``mask``: seen from the same side (:func:`along_ray`), its
    silhouette centred on the region's centre, at the depth that makes the silhouette's area the region's.
    ``None`` when the mask or the silhouette is too small to say (fewer than 20 pixels), or when the depth
    would change by more than ``max_depth_ratio`` either way."""
    from mfpose.model.render import depth_map

    if pose[2] <= 0:
        return None
    ys, xs = np.nonzero(largest_region(mask))
    if len(xs) < 20:
        return None
    Kinv = np.linalg.inv(K)
    centre = np.array([xs.mean(), ys.mean(), 1.0])
    ray = Kinv @ centre
    start = along_ray(pose, ray * pose[2] / ray[2])
    for _ in range(3):  # the splatted silhouette's border does not scale with depth: settle where it matches
        sil_y, sil_x = np.nonzero(np.isfinite(depth_map(model.vertices, K, start, mask.shape)))
        if len(sil_x) < 20:
            return None
        depth = start[2] * np.sqrt(len(sil_x) / len(xs))
        offset = np.array([sil_x.mean(), sil_y.mean()]) - (K @ start[:3] / start[2])[:2]  # silhouette less origin
        target = Kinv @ np.append(centre[:2] - offset * start[2] / depth, 1.0)
        start = along_ray(start, target * depth / target[2])
    if not 1 / max_depth_ratio <= start[2] / pose[2] <= max_depth_ratio:
        return None
    return start


def score(refined: Refined) -> float:
    """How well a refined pose explains the frame: its silhouette IoU, times the colours' agreement
    ``1 - colour_error / 255`` when an image was compared (an outline cannot tell a box from its turn
    by 180°; its faces' colours can)."""
    agreement = 1.0 if np.isnan(refined.colour_error) else 1 - refined.colour_error / 255
    return refined.iou * agreement


class Refiner:
    """Multi-start render-and-compare for one object model (and its retrieval index, when it has one)."""

    def __init__(
        self,
        model: ObjectModel,
        cfg: RefineConfig | None = None,
        bank: RetrievalBank | None = None,
        views: ViewFeatures | None = None,
    ):
        self.model, self.cfg, self.bank = model, cfg or RefineConfig(), bank
        self.pose_refiner = PoseRefiner(model, self.cfg)
        self.agreement = None  # the pick by the training views' features (cfg.pick = "features")
        if views is not None and self.cfg.pick == "features":
            surface = self.pose_refiner.surface
            self.agreement = ViewAgreement(views, surface.points, surface.normals, self.cfg.pick_views)

    @classmethod
    def load(cls, folder: Path | str, cfg: RefineConfig | None = None) -> Refiner:
        """The refiner of a model folder; a :class:`ModelError` names a missing or broken model or index."""
        model = ObjectModel.load(folder)
        cfg = cfg or RefineConfig()
        try:
            bank = RetrievalBank.load(folder)
            views = ViewFeatures.load(folder) if cfg.pick == "features" else None
        except ValueError as e:
            raise ModelError(str(e)) from None
        if cfg.pick == "features" and views is None:  # a model built by an older mfpose
            warnings.warn(
                f"{Path(folder) / VIEW_FEATURES}: not there; the refiner picks by the outline (and searches no turn) "
                f"until `mfpose model build` builds the model again",
                stacklevel=2,
            )
        if bank is not None and bank.descriptor != DESCRIPTOR:  # an older mfpose's index: not comparable
            if cfg.retrieval:
                warnings.warn(
                    f"{Path(folder) / BANK}: an index of {bank.descriptor!r} features, not {DESCRIPTOR!r}; retrieval "
                    f"is off until `mfpose model build` builds the model again",
                    stacklevel=2,
                )
            bank = None
        return cls(model, cfg, bank, views)

    def starts(
        self, image: np.ndarray | None, mask: np.ndarray, pose: np.ndarray, retrieve: bool, K: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """``pose``; with ``cfg.mask_start`` (and ``K``) it moved onto the mask (:func:`mask_start`); when
        ``retrieve`` (and an image and index are there), the retrieved views' starts: at ``pose``'s position,
        or, where it moved onto the mask, each view moved onto the mask in turn (a Regressor that memorised a
        few real positions is 10 cm off, and a retrieved turn is no use there)."""
        starts = [np.asarray(pose, np.float64)]
        moved = None
        if self.cfg.mask_start and K is not None:
            K = np.asarray(K, np.float64)
            moved = mask_start(self.model, starts[0], K, mask, self.cfg.mask_start_depth_ratio)
            if moved is not None:
                starts.append(moved)
        if retrieve and self.cfg.retrieval and self.bank is not None and image is not None and pose[2] > 0:
            anchor = starts[0] if moved is None else moved
            for view in self.bank.nearest(image, mask, self.cfg.retrieval):
                start = along_ray(view, anchor[:3])
                settled = None
                if moved is not None:  # at the depth where this view's own silhouette fills the mask
                    settled = mask_start(self.model, start, K, mask, self.cfg.mask_start_depth_ratio)
                starts.append(start if settled is None else settled)
        return starts

    def refine(
        self,
        image: np.ndarray | None,
        mask: np.ndarray,
        K: np.ndarray,
        pose: np.ndarray,
        retrieve: bool = True,
        occluder: np.ndarray | None = None,
    ) -> Refined:
        """The best of the refined starts: ``pose``'s own (``start`` 0) unless a retrieved one scores
        (:func:`score`) more than ``cfg.retrieval_margin`` higher; with the pick by features (``cfg.pick``), the
        one whose features agree best with the training views', each refined start first turned to where they agree
        best near it (``cfg.search_rounds``). ``occluder``: the depth map of what is known
        to hide the object (:meth:`PoseRefiner.refine`)."""
        starts = list(enumerate(self.starts(image, mask, pose, retrieve, K)))
        frame = None
        if self.agreement is not None and image is not None and (len(starts) > 1 or self.cfg.search_rounds):
            frame = self.agreement.views.describe(image)
            before = [self.agreement(start, K, frame, mask) for _, start in starts[1:]]
            best_first = np.argsort(-np.asarray(before), kind="stable")
            starts = starts[:1] + [starts[1 + j] for j in sorted(best_first[: self.cfg.pick_starts])]
        found = []
        for i, start in starts:
            refined = self.pose_refiner.refine(image, mask, K, start, occluder)
            if frame is not None:
                refined = self._searched(image, mask, K, refined, frame, occluder)
            refined.start = i
            found.append(refined)
        if frame is not None:
            return max(found, key=lambda r: self.agreement(r.pose, K, frame, mask) if r.steps else -np.inf)
        best, bar = None, -np.inf
        for r in found:
            if score(r) > bar:
                best, bar = r, score(r) + (self.cfg.retrieval_margin if r.start == 0 else 0.0)
        return best

    def _searched(self, image, mask, K, refined: Refined, frame: np.ndarray, occluder) -> Refined:
        """``refined`` after ``cfg.search_rounds`` rounds of the features' search for its turn
        (:meth:`ViewAgreement.search`), each refined against the outline again."""
        for _ in range(self.cfg.search_rounds if refined.steps else 0):
            turned = self.agreement.search(refined.pose, K, frame, mask, self.cfg.search_deg)
            again = self.pose_refiner.refine(image, mask, K, turned, occluder)
            if again.steps:
                refined = again
        return refined

    def snap(self, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """``mask`` ``(H, W)`` bool snapped onto RGB ``image``'s edges as the masks the model was carved from were
        (its card's ``snap``, :func:`~mfpose.model.snap.snap_mask`); ``mask`` itself where they were not."""
        how = self.model.card.get("snap")
        return mask if not how else snap_mask(image, mask, int(how["iterations"]), int(how["band_px"]))

    def confidence(self, refined: Refined) -> float:
        """The refined IoU as a confidence in [0, 1]: 0.5 at ``lost_iou``, 1 from twice it up."""
        return float(min(1.0, refined.iou / (2 * self.cfg.lost_iou))) if self.cfg.lost_iou > 0 else 1.0
