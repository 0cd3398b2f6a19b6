"""The runtime tracker (SPEC §8): image in, pose + confidence + lost flag out, with per-stage latency.

Per frame::

    preprocess  uint8 RGB (H, W, 3) -> float (1, 3, H, W) in [0, 1]
    segment     optional: the Segmenter's mask; the object pasted on black (the Regressor's segmented input)
    regress     PoseNet: resize -> Regressor (one pass through the shared base) [+ the Labeler's GAP head]
    refine      optional: render-and-compare of the self-built object model against the mask
                (:mod:`mfpose.refine`); its silhouette IoU is one more presence signal
    filter      temporal filter on SE(3) (:mod:`mfpose.tracker.filters`), reset when the object is lost

Confidence in [0, 1] comes from a cheap presence signal: with a Segmenter, the mask's area (1 from
``mask_reference`` of the image up; at the default 1 %, with ``lost_threshold`` 0.5, a mask under
0.5 % of the image is lost: on sim0's test2 that flags 98-100 % of the room's noclass frames, whose
false positives on the floor stay below it, and at most 1 % of the mug's); without one, the Labeler
classifier's probability of the object (its noclass probability is the "absent" signal). When both
frozen bases are the same pretrained network at the same input size, the classifier's head reads the
Regressor's base features: no second pass. ``lost`` is ``confidence < lost_threshold``; a lost frame
keeps its raw pose but restarts the filter, so re-detection starts from a fresh measurement. Without
any presence signal the confidence is 1 and nothing is ever lost (``presence_signal == "none"``).
With refinement, the refined silhouette's IoU with the mask is a signal too (0.5 at the refiner's
``lost_iou``), and the refinement starts from retrieved training views as well when the previous frame
was lost (``retrieval="lost"``: re-detection) or on every frame (``"always"``: frames unrelated). A Regressor
of several members votes on the turn: where they agree it stands (``RefineConfig.agreed_deg``), where they
disagree refinement also starts from it turned about the object's axis (``spin_deg``).

Poses are the Regressor's: the object's pose relative to its origin pose O (the dataset's labels,
``[x, y, z, qx, qy, qz, qw]``, metres, xyzw).
"""

from __future__ import annotations

import copy
import time
import warnings
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mfpose.config import RegressorConfig
from mfpose.geometry import pose_compose, rotvec_to_quat
from mfpose.io import read_json_object
from mfpose.tracker.filters import PoseFilter, make_filter

if TYPE_CHECKING:
    from mfpose.refine import Refined

STAGES = ("preprocess", "segment", "regress", "refine", "filter")
RETRIEVAL = ("lost", "always")  # when refinement also starts from retrieved training views
SIZE_MISMATCH = ("resize", "refuse")  # what Tracker does with an image of another size than the run's
RECROP_START = -1  # Refined.start of the pose refined from the re-cropped orientation (RefineConfig.recrop)
SPIN_START_BELOW, SPIN_START_ABOVE = -2, -3  # ... from the start turned about the object's z (RefineConfig.spin_deg)


class TrackerError(ValueError):
    """A run or setting the tracker cannot use; the message says why in one sentence."""


@dataclass
class PoseEstimate:
    """One frame's result. ``pose`` ``(7,)`` is filtered, ``raw_pose`` before the filter (the refined pose with
    refinement), ``regressor_pose`` the Regressor's own; ``refined_iou`` the refinement's score (nan without);
    ``latency_ms`` maps each stage (and ``total``) to milliseconds; ``mask`` ``(H, W)`` bool when segmented (with
    refinement, snapped onto the image's edges as the object model's masks were: the mask the pose was fitted to);
    ``members_deg`` the farthest orientation member from the members' mean (:func:`members_spread_deg`), inf
    where the refiner holds no vote (``agreed_deg``, ``spin_deg``) or the Regressor has no members."""

    pose: np.ndarray
    confidence: float
    lost: bool
    latency_ms: dict[str, float]
    raw_pose: np.ndarray
    mask: np.ndarray | None = None
    signals: dict[str, float] = field(default_factory=dict)
    regressor_pose: np.ndarray | None = None
    refined_iou: float = float("nan")
    object: str | None = None  # the library's name of the object (LibraryTracker); None for one object
    members_deg: float = float("inf")


class PoseNet(nn.Module):
    """Regressor (+ presence head) as one module: images ``(B, 3, H, W)`` in [0, 1] at the camera's size
    -> ``(poses (B, 7), presence (B,))``; presence is 1 without a classifier.

    ``image_scale`` resizes to the Regressor's training scale (area interpolation, as in training);
    the classifier sees ``classifier_size`` (``None``: the input's size) and shares the Regressor's
    base features when ``share_base`` and both sizes agree.
    """

    def __init__(
        self,
        regressor: nn.Module,
        norm,
        image_scale: float = 1.0,
        classifier: nn.Module | None = None,
        classifier_size: tuple[int, int] | None = None,
        presence_index: int | None = None,
        share_base: bool = False,
        cropper=None,
        object_name: str | None = None,
    ):
        super().__init__()
        self.regressor, self.image_scale, self.cropper, self.object_name = regressor, image_scale, cropper, object_name
        self.register_buffer("position_mean", torch.as_tensor(norm[0], dtype=torch.float32).reshape(1, 3))
        self.register_buffer("position_std", torch.as_tensor(norm[1], dtype=torch.float32).reshape(1, 3))
        self.classifier, self.classifier_size, self.presence_index = classifier, classifier_size, presence_index
        self.share_base = share_base
        if share_base and classifier is not None:
            classifier.backbone = None  # its weights are the Regressor's base: do not hold them twice

    def regressor_size(self, h: int, w: int) -> tuple[int, int]:
        """The Regressor's input size for an image of ``h`` x ``w`` (as ``mfpose.regressor.predict.input_size``)."""
        return max(16, round(h * self.image_scale)), max(16, round(w * self.image_scale))

    def shares(self, h: int, w: int) -> bool:
        """Whether the classifier reads the Regressor's base features for images of ``h`` x ``w``."""
        return (
            self.classifier is not None
            and self.share_base
            and (self.classifier_size or (h, w)) == self.regressor_size(h, w)
        )

    def orientation_at(self, images: torch.Tensor, positions: np.ndarray) -> torch.Tensor:
        """The orientation sibling's label quaternions ``(B, 4)`` on crops of ``images`` (as :meth:`forward`'s)
        around label positions ``(B, 3)`` instead of its own predicted ones (a Regressor with a crop only)."""
        if self.cropper is None:
            raise TrackerError("this Regressor has no orientation crop (--orientation-crop) to move")
        size = self.regressor_size(int(images.shape[-2]), int(images.shape[-1]))
        x = images if size == tuple(images.shape[-2:]) else F.interpolate(images, size=size, mode="area")
        return self.cropper.orientation(
            self.regressor, x, np.asarray(positions, np.float64), [self.object_name] * len(x)
        )

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h, w = int(images.shape[-2]), int(images.shape[-1])  # plain ints, also while TorchScript traces
        size = self.regressor_size(h, w)
        x = images if size == (h, w) else F.interpolate(images, size=size, mode="area")
        model = self.regressor
        f = model.base(x)
        if self.cropper is None:
            p, q = model.forward_features(f, f if model.orientation_end is None else model.orientation_features(x))
            p = p * self.position_std + self.position_mean
        else:  # as predict_poses: the orientation sibling sees a crop around the predicted position (eager only)
            p = model.position(f) * self.position_std + self.position_mean
            q = self.cropper.orientation(model, x, p.detach().double().cpu().numpy(), [self.object_name] * len(x))
        presence = torch.ones(len(x), dtype=p.dtype, device=p.device)
        if self.classifier is not None:
            if self.shares(h, w):
                features = f
            else:
                cls_size = self.classifier_size or (h, w)
                xc = images if cls_size == (h, w) else F.interpolate(images, size=cls_size, mode="area")
                features = self.classifier.backbone(xc)
            probs = self.classifier.head(features)[0].softmax(1)
            # without the tracked object among its classes: anything but noclass (class 0 of every Labeler)
            presence = probs[:, self.presence_index] if self.presence_index is not None else 1 - probs[:, 0]
        return torch.cat([p, q], 1), presence


class SegmenterNet(nn.Module):
    """A Segmenter (``.logits``, ``.model``) as a module: images ``(B, 3, H, W)`` in [0, 1] -> class map
    ``(B, H, W)``: the likeliest class, or with ``object_threshold`` the likeliest object wherever the
    probability of some object (1 less the background's) is above it (:class:`~mfpose.config.RefineConfig`'s
    ``mask_threshold``)."""

    def __init__(self, segmenter, object_threshold: float | None = None):
        super().__init__()
        self.model = segmenter.model  # registered, so its weights travel with exports
        self._segmenter = segmenter
        self.object_threshold = object_threshold

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        logits = self._segmenter.logits(images)
        if self.object_threshold is None:
            return logits.argmax(1)
        p = logits.softmax(1)
        objects = p[:, 1:].argmax(1) + 1
        return objects * (p[:, 0] < 1 - self.object_threshold).to(objects.dtype)


class Tracker:
    """``Tracker.load(RUN)`` then ``tracker.update(image) -> PoseEstimate`` per frame (RGB uint8 ``(H, W, 3)``).

    ``net`` maps float images ``(1, 3, H, W)`` to ``(pose (1, 7), presence (1,))``; ``segment_net``
    (optional) maps them to a class map ``(1, H, W)``: :class:`PoseNet` / :class:`SegmenterNet`, or
    their exported versions (:mod:`mfpose.tracker.export`).

    ``image_size`` ``(H, W)`` is the size the networks were trained on (``None``: any). An image of
    another size is, by ``on_size_mismatch``, resized to it (``"resize"``, as training resized its
    images; ``report`` says so once, by default as a warning) or refused (``"refuse"``): networks
    fed another scale return other poses without a word.

    ``fold``: the PyTorch networks run as copies made for the CPU (:func:`~mfpose.backbones.inference_copy`:
    batch norms folded, channels-last weights; the same poses to rounding, 1.8x as fast), as
    :meth:`load` and ``mfpose bench`` make them; off, ``net`` and ``segment_net`` are used as given.
    """

    def __init__(
        self,
        net,
        segment_net=None,
        segmenter_classes: list[str] | None = None,
        object_name: str | None = None,
        filter: PoseFilter | str = "none",
        lost_threshold: float = 0.5,
        mask_reference: float = 0.01,
        has_presence: bool = False,
        segment_input: bool = True,
        camera=None,
        runtime: str = "torch",
        image_size: tuple[int, int] | None = None,
        on_size_mismatch: str = "resize",
        report: Callable[[str], None] | None = None,
        refiner=None,
        retrieval: str = "lost",
        regressor_config=None,
        fold: bool = False,
    ):
        if on_size_mismatch not in SIZE_MISMATCH:
            raise TrackerError(f"on_size_mismatch is {on_size_mismatch!r}; choose {' or '.join(SIZE_MISMATCH)}")
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.on_size_mismatch, self.report, self._resized_from = on_size_mismatch, report, None
        self.net, self.segment_net, self.object_name = net, segment_net, object_name
        if fold:
            self.fold()
        self.filter = make_filter(filter) if isinstance(filter, str) else filter
        self.lost_threshold, self.mask_reference = lost_threshold, mask_reference
        self.has_presence, self.segment_input, self.camera, self.runtime = has_presence, segment_input, camera, runtime
        classes = segmenter_classes or []
        self.mask_class = (
            classes.index(object_name) if object_name in classes else None
        )  # None: any non-background class
        self.segmenter_classes = classes
        if retrieval not in RETRIEVAL:
            raise TrackerError(f"retrieval is {retrieval!r}; choose {' or '.join(RETRIEVAL)}")
        if refiner is not None and (segment_net is None or camera is None):
            raise TrackerError(
                "refinement needs the Segmenter's mask and the dataset's camera model (K, camera_to_robot, origin)"
            )
        if refiner is not None and refiner.cfg.recrop and getattr(net, "cropper", None) is None:
            raise TrackerError(
                "recrop looks again with the Regressor's orientation crop; this Regressor has none "
                "(train it with --orientation-crop, or set recrop = false)"
            )
        self.refiner, self.retrieval, self._was_lost = refiner, retrieval, True
        self.regressor_config = regressor_config  # the RegressorConfig of a run (Tracker.load); None otherwise

    def fold(self, shared: Sequence[nn.Module] = ()) -> None:
        """Run the PyTorch networks as copies made for the CPU (:func:`~mfpose.backbones.inference_copy`),
        reading the ``shared`` modules (inference copies themselves) as they are."""
        from mfpose.backbones import inference_copy

        example = _example_image(self.image_size or (240, 427))
        self.net, self.segment_net = (
            inference_copy(n, example, shared) if isinstance(n, nn.Module) else n for n in (self.net, self.segment_net)
        )

    @property
    def presence_signal(self) -> str:
        return "mask" if self.segment_net is not None else "classifier" if self.has_presence else "none"

    @classmethod
    def load(
        cls,
        run: Path | str,
        filter: PoseFilter | str = "none",
        segment: bool | None = None,
        presence: bool = True,
        lost_threshold: float = 0.5,
        mask_reference: float = 0.01,
        data: Path | str | None = None,
        on_size_mismatch: str = "resize",
        report: Callable[[str], None] | None = None,
        refine: bool = False,
        refine_config=None,
        retrieval: str = "lost",
        fold: bool = True,
    ) -> Tracker:
        """The tracker of a run folder: the Regressor at ``RUN/regressor/`` (a pipeline run) or ``RUN/``,
        the Segmenter at ``RUN/segmenter/``, the Labeler's classifier at ``RUN/labeler/`` (for a
        pipeline run, both in its shared group, :func:`mfpose.runs.stage_folder`).

        ``segment``: ``None`` segments when the Regressor was trained on segmented images, and for a
        segment-and-paste Regressor when a Segmenter is there (its mask then only gives the confidence);
        ``True`` also segments for any raw-image Regressor.
        ``presence``: use the Labeler's classifier as the presence signal when not segmenting.
        ``data``: a dataset whose camera model the overlays use (default: the Regressor's own).
        ``on_size_mismatch``, ``report``: for images of another size than the Regressor's training
        images (:class:`Tracker`).
        ``refine``: refine every pose with the object model at ``RUN/model/`` (for a pipeline run, in its
        shared group), with ``refine_config`` (a :class:`~mfpose.config.RefineConfig`; default the run's own,
        a pipeline run's ``[refiner]``, else the cpu profile) and ``retrieval`` (:class:`Tracker`); it needs
        the Segmenter. ``fold``: run the PyTorch networks as copies made for the CPU (:class:`Tracker`).

        An object library (``RUN/library.json``, :mod:`mfpose.library`) loads as a
        :class:`~mfpose.tracker.library.LibraryTracker`, whose ``track(image)`` returns a pose per object found.
        """
        from mfpose.regressor.predict import RegressorError, load_regressor

        run = Path(run)
        if (run / "library.json").is_file():
            if refine or segment is False:
                raise TrackerError(f"{run}: a library tracks with each object's Segmenter and without refinement")
            return LibraryTracker.load(run, filter, lost_threshold, mask_reference, data, on_size_mismatch, report)
        reg_dir = run / "regressor" if (run / "regressor" / "checkpoint.pt").is_file() else run
        if not (reg_dir / "checkpoint.pt").is_file():
            raise TrackerError(
                f"{run}: no Regressor to track with (neither regressor/checkpoint.pt nor checkpoint.pt); "
                f"train one with `mfpose regress train` or `mfpose pipeline run`"
            )
        try:
            model, cfg, norm, cropper = load_regressor(reg_dir)
        except RegressorError as e:
            raise TrackerError(str(e)) from None
        object_name = None if cfg.objects == "all" else cfg.objects
        if cropper is not None and object_name is None:
            object_name = next(iter(cropper.origins))
        run_config = _read_config(reg_dir)
        trained_on = _training_data(run_config)
        camera = _camera(data, trained_on)
        if cfg.input == "segmented" and segment is False:
            raise TrackerError(f"{reg_dir}: this Regressor was trained on segmented images; it needs the Segmenter")
        from mfpose.runs import RunFolderError, stage_folder

        try:
            stages = stage_folder(run)  # a pipeline run's Labeler and Segmenter are in its shared group
        except RunFolderError as e:
            raise TrackerError(str(e)) from None
        if refine and segment is False:
            raise TrackerError("refinement compares the model with the Segmenter's mask; it cannot run without it")
        segment = True if refine else segment
        if segment is None:
            # segment-and-paste needs no Segmenter to regress, but its mask is the presence signal that holds in
            # a new room (sim0 test2: 98 % of noclass frames lost vs 0 % by the classifier, which saw one room)
            segment = cfg.input == "segmented" or bool(
                cfg.paste_backgrounds and (stages / "segmenter" / "checkpoint.pt").is_file()
            )
        segmenter = _load_segmenter(stages) if segment else None
        refiner = _load_refiner(run, stages, refine_config or run_refine_config(run)) if refine else None
        classifier, classifier_size, index, share = None, None, None, False
        if presence and segmenter is None and (stages / "labeler" / "checkpoint.pt").is_file():
            from mfpose.labeler.classifier import LabelerError, load_model

            try:
                classifier, lab_cfg, _ = load_model(stages)
            except LabelerError as e:
                raise TrackerError(str(e)) from None
            classifier_size = tuple(lab_cfg.image_size) if lab_cfg.image_size else None
            index = classifier.classes.index(object_name) if object_name in classifier.classes else None
            share = _same_base(classifier.backbone, model.base)
        net = PoseNet(
            model, norm, cfg.image_scale, classifier, classifier_size, index, share, cropper, object_name
        ).eval()
        seg_net, seg_classes = (
            (None, None)
            if segmenter is None
            else (
                SegmenterNet(segmenter, refiner.cfg.mask_threshold if refiner is not None else None).eval(),
                list(segmenter.classes),
            )
        )
        return cls(
            net,
            seg_net,
            seg_classes,
            object_name,
            filter,
            lost_threshold,
            mask_reference,
            has_presence=classifier is not None,
            segment_input=cfg.input == "segmented",
            camera=camera,
            image_size=run_config.get("image_size") or (trained_on and trained_on.image_size),
            on_size_mismatch=on_size_mismatch,
            report=report,
            refiner=refiner,
            retrieval=retrieval,
            regressor_config=cfg,
            fold=fold,
        )

    def reset(self) -> None:
        """Forget the temporal state (a new sequence)."""
        self.filter.reset()
        self._was_lost = True

    @torch.no_grad()
    def update(
        self, image: np.ndarray, dt: float = 1.0, region: np.ndarray | None = None, ee_pose: np.ndarray | None = None
    ) -> PoseEstimate:
        """Track one RGB uint8 image ``(H, W, 3)``; ``dt``: frames since the previous call.

        ``ee_pose`` ``(7,)``: the gripper's pose E (robot frame) when the image was taken; with refinement and
        the robot's hand in the camera model (``RefineConfig.hand``), the pixels the hand may hide are left out.

        ``region`` ``(H, W)`` bool: where the object is (the library's presence map); only the parts of the
        Segmenter's mask (8-connected) that touch it are kept (all, when none does), before the mask's
        test, the cut-out and refinement: the objects beside it are dropped, its own outline is not cut.
        """
        check_image(image)
        ms: dict[str, float] = {}
        t0 = t = time.perf_counter()
        size = image.shape[:2]
        if self.image_size is not None and size != self.image_size:
            image = self._fit(image)
        x = torch.tensor(image).permute(2, 0, 1)[None].float().div_(255)  # a copy: camera buffers may be read-only
        t = _lap(ms, "preprocess", t)
        mask_in, signals = None, {}
        if self.segment_net is not None:
            labels = self.segment_net(x)[0]
            if region is not None:
                keep = _parts_touching(labels.numpy() > 0, _resized_mask(region, tuple(labels.shape)))
                labels = labels * torch.from_numpy(keep).to(labels.dtype)
            mask_t = labels == self.mask_class if self.mask_class is not None else labels > 0
            signals["mask"] = min(1.0, float(mask_t.float().mean()) / self.mask_reference)
            if self.segment_input:  # every class on black, as the offline pass (segment_dataset) wrote them
                x = x * (labels > 0).to(x.dtype)
            mask_in = mask_t.numpy()  # at the size the networks saw (the image's, fitted)
            t = _lap(ms, "segment", t)
        voting = self.refiner is not None and (self.refiner.cfg.agreed_deg > 0 or self.refiner.cfg.spin_deg > 0)
        with members_seen(self.net if voting else None) as members:
            pose_t, presence = self.net(x)
        raw = pose_t[0].double().numpy()
        spread = members_spread_deg(members)  # inf without members: no vote
        if self.has_presence:
            signals["classifier"] = float(presence[0])
        t = _lap(ms, "regress", t)
        regressed, iou = raw, float("nan")
        if self.refiner is not None:
            raw, iou, mask_in = self._refine(image, mask_in, raw, signals, x, spread, ee_pose)  # the mask it fitted
            agreed = self.refiner.cfg.agreed_deg
            if raw is not regressed and agreed > 0 and spread <= agreed:
                raw = np.concatenate([raw[:3], regressed[3:]])  # RefineConfig.agreed_deg: the members' turn
            t = _lap(ms, "refine", t)
        mask = None if mask_in is None else _resized_mask(mask_in, size)  # the mask of the image as given
        confidence = min(signals.values()) if signals else 1.0
        lost = confidence < self.lost_threshold
        self._was_lost = lost
        if lost:
            self.filter.reset()  # re-detection starts afresh
            pose = raw.copy()
        else:
            pose = self.filter(raw, dt)
        t = _lap(ms, "filter", t)
        ms["total"] = 1000 * (t - t0)
        return PoseEstimate(pose, confidence, lost, ms, raw, mask, signals, regressed, iou, members_deg=spread)

    def _refine(
        self,
        image: np.ndarray,
        mask: np.ndarray,
        pose: np.ndarray,
        signals: dict,
        x: torch.Tensor,
        spread: float = float("inf"),
        ee_pose: np.ndarray | None = None,
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """The refined label pose, its IoU and the mask it was refined against (``mask`` snapped onto the image as
        the model's masks were, :meth:`Refiner.snap`); ``signals["refine"]`` its confidence (0 when nothing to refine).
        ``x``: the networks' input, for ``RefineConfig.recrop`` (:meth:`_crop_moved`); ``spread``: how far the
        Regressor's members are apart (:func:`members_spread_deg`), for ``RefineConfig.spin_deg``; ``ee_pose``:
        the gripper's, for ``RefineConfig.hand``."""
        h, w = image.shape[:2]
        if self.camera.in_camera(pose, self.object_name) is None:
            raise TrackerError(f"the camera model has no origin pose for {self.object_name!r}; refinement needs it")
        retrieve = self.retrieval == "always" or self._was_lost
        mask = self.refiner.snap(image, mask)  # as the model's masks were: like with like
        K = self.camera.K_for(h, w)
        occluder = None
        if ee_pose is not None and self.refiner.cfg.hand:
            occluder = self.camera.hand_depth(ee_pose, self.object_name, h, w)
        recrop = self.refiner.cfg.recrop
        begin = pose
        if recrop:  # the mask's centre, at the Regressor's depth, may put the crop where training's were
            centre = self._mask_centre(mask, K, pose)
            if centre is not None and self._crop_moved(pose[:3], centre):
                begin = np.concatenate([pose[:3], self._orientation_at(x, centre)])
        start = self.camera.in_camera(begin, self.object_name)
        refined = self.refiner.refine(image, mask, K, start, retrieve=retrieve, occluder=occluder)
        if refined.steps and recrop:
            refined = self._recropped(image, mask, K, begin, refined, x, occluder)
        spin = self.refiner.cfg.spin_deg
        if refined.steps and spin > 0 and self.refiner.cfg.spin_spread_deg < spread < float("inf"):
            refined = self._spun(image, mask, K, begin, refined, spin, occluder)
        signals["refine"] = self.refiner.confidence(refined)
        if refined.steps == 0:  # nothing to refine against (an empty mask): the Regressor's pose stands
            return pose, refined.iou, mask
        return self.camera.to_label(refined.pose, self.object_name), refined.iou, mask

    def _mask_centre(self, mask: np.ndarray, K: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
        """The label position on the ray through the mask's centre at ``pose``'s depth; ``None`` for a mask
        under 20 pixels."""
        ys, xs = np.nonzero(mask)
        if len(xs) < 20:
            return None
        ray = np.linalg.solve(K, [xs.mean() + 0.5, ys.mean() + 0.5, 1.0])
        depth = self.camera.in_camera(pose, self.object_name)[2]
        return self.camera.to_label(np.r_[ray * depth / ray[2], 0, 0, 0, 1.0], self.object_name)[:3]

    def _crop_moved(self, start: np.ndarray, end: np.ndarray) -> bool:
        """Whether the orientation crop at label position ``end`` lies beyond the Regressor's training jitter
        (``crop_jitter``; :meth:`ObjectCropper.window_change`) from the one at ``start``: such a crop showed the
        object as no training crop did (``RefineConfig.recrop``)."""
        jitter = self.regressor_config.crop_jitter if self.regressor_config is not None else RegressorConfig.crop_jitter
        return bool(self.net.cropper.window_change(start[None], end[None], [self.object_name])[0] > jitter)

    def _orientation_at(self, x: torch.Tensor, position: np.ndarray) -> np.ndarray:
        """The orientation sibling's label quaternion ``(4,)`` on a crop of ``x`` at label ``position``."""
        return self.net.orientation_at(x, position[None])[0].detach().double().numpy()

    def _recropped(self, image, mask, K, pose: np.ndarray, refined: Refined, x: torch.Tensor, occluder) -> Refined:
        """After refinement (``RefineConfig.recrop``): where the refined position moves the orientation crop
        beyond the training jitter (:meth:`_crop_moved`), the sibling's answer on a crop there, at the refined
        position, is refined too, and the better scoring of the two is kept."""
        from mfpose.refine.refiner import score

        position = self.camera.to_label(refined.pose, self.object_name)[:3]
        if not self._crop_moved(pose[:3], position):
            return refined
        start = self.camera.in_camera(np.concatenate([position, self._orientation_at(x, position)]), self.object_name)
        second = self.refiner.refine(image, mask, K, start, retrieve=False, occluder=occluder)
        second.start = RECROP_START
        return second if score(second) > score(refined) else refined

    def _spun(self, image, mask, K, pose: np.ndarray, refined: Refined, deg: float, occluder) -> Refined:
        """``RefineConfig.spin_deg``: label ``pose`` turned by -``deg`` and +``deg`` about the object's z axis, each
        refined; the best scoring of those, where it beats ``refined``'s score by ``spin_margin``, else ``refined``."""
        from mfpose.refine.refiner import score

        best, bar = refined, score(refined) + self.refiner.cfg.spin_margin
        for sign, start in ((-1, SPIN_START_BELOW), (1, SPIN_START_ABOVE)):
            turned = self.camera.in_camera(spun(pose, sign * deg), self.object_name)
            found = self.refiner.refine(image, mask, K, turned, retrieve=False, occluder=occluder)
            found.start = start
            if score(found) > bar:
                best, bar = found, score(found)
        return best

    def _fit(self, image: np.ndarray) -> np.ndarray:
        """``image`` at the run's size, or a :class:`TrackerError` (``on_size_mismatch="refuse"``)."""
        import cv2

        (h, w), (th, tw) = image.shape[:2], self.image_size
        if self.on_size_mismatch == "refuse":
            raise TrackerError(
                f"the image is {h}x{w} but this run was trained on {th}x{tw} images; "
                f"resize the input or let the tracker resize it (on_size_mismatch='resize')"
            )
        if self._resized_from != (h, w):
            self._resized_from = (h, w)
            message = f"the images are {h}x{w}, this run was trained on {th}x{tw}: resizing them to {th}x{tw}"
            (self.report or (lambda m: warnings.warn(m, stacklevel=3)))(message)
        return cv2.resize(image, (tw, th), interpolation=cv2.INTER_AREA)  # as training's area interpolation

    def stages(self) -> list[str]:
        """The stages this tracker runs, in order (the keys of ``latency_ms`` besides ``total``)."""
        return [
            s
            for s in STAGES
            if (s != "segment" or self.segment_net is not None) and (s != "refine" or self.refiner is not None)
        ]


class LibraryTracker:
    """Track every object of a library (:meth:`load`) in each frame: :meth:`track` ``(image) -> [PoseEstimate]``.

    Per frame: one pass of the shared frozen base on the raw image gives every object's presence
    probability (:class:`~mfpose.library.PresenceHeads`, one 1x1 convolution of its feature map); then,
    for each object at or above ``presence_threshold`` only, its own :class:`Tracker`: its Segmenter's
    mask (the region; lost below the mask's confidence), its Regressor siblings on the shared base
    instance, its filter. An object is found when its presence passes and its mask is not lost; an
    object not run on a frame has its filter reset, so that it restarts from a fresh measurement when it
    comes back. With ``gate_masks``, an object's mask keeps only its parts that touch its region on the presence
    map (:func:`~mfpose.library.object_region`), so that its Segmenter does not take in the objects beside it.

    ``trackers`` maps each object to its own :class:`Tracker` (all reading one ``base`` instance),
    ``heads`` are the stacked presence units on ``base``'s feature map of the image at ``input_size``.
    ``last_latency_ms`` holds the last frame's ``presence`` ms, each object run's ms and the ``total``;
    ``last_presence`` each object's presence probability on the last frame.
    """

    def __init__(
        self,
        trackers: dict[str, Tracker],
        base: torch.nn.Module,
        heads,
        input_size: tuple[int, int],
        presence_threshold: float = 0.5,
        gate_masks: bool = True,
        fold: bool = False,
    ):
        if list(trackers) != list(heads.names):
            raise TrackerError(f"the presence heads name {heads.names}, the trackers {list(trackers)}")
        if fold:  # the base once, then each object's networks reading that one copy
            from mfpose.backbones import inference_copy

            base = inference_copy(base, _example_image(tuple(input_size)))
            for t in trackers.values():
                t.net.regressor.base = base
                t.fold(shared=(base,))
        self.trackers, self.base, self.heads = trackers, base.eval(), heads
        self.input_size, self.presence_threshold = tuple(input_size), presence_threshold
        self.gate_masks = gate_masks
        self.last_latency_ms: dict[str, float] = {}
        self.last_presence: dict[str, float] = {}
        self.report: Callable[[str], None] | None = None

    @property
    def object_names(self) -> list[str]:
        return list(self.trackers)

    @classmethod
    def load(
        cls,
        root: Path | str,
        filter: PoseFilter | str = "none",
        lost_threshold: float = 0.5,
        mask_reference: float = 0.01,
        data: Path | str | None = None,
        on_size_mismatch: str = "resize",
        report: Callable[[str], None] | None = None,
        presence_threshold: float | None = None,
        objects: list[str] | None = None,
        gate_masks: bool = True,
        fold: bool = True,
    ) -> LibraryTracker:
        """The tracker of the library at ``root`` (``objects``: a subset of its objects, default all).

        ``presence_threshold`` defaults to the one each object was added with (the largest, if they differ).
        ``gate_masks``: keep only the parts of each object's Segmenter mask that touch its region on the
        presence map. ``fold``: run the networks as copies made for the CPU, the shared base one copy.
        """
        from mfpose.library import Library, LibraryError, weights_hash

        try:
            lib = Library.open(root)
            names = lib.names if objects is None else list(objects)
            if not names:
                raise LibraryError(f"{root}: the library holds no object yet; add one with `mfpose library add`")
            heads = lib.presence_heads(names)
            cards = {n: lib.card(n) for n in names}
        except LibraryError as e:
            raise TrackerError(str(e)) from None
        trackers: dict[str, Tracker] = {}
        base = None
        for name in names:
            t = Tracker.load(
                lib.folder(name),
                filter=copy.deepcopy(filter),
                segment=True,
                presence=False,
                lost_threshold=lost_threshold,
                mask_reference=mask_reference,
                data=data,
                on_size_mismatch=on_size_mismatch,
                report=report,
                fold=False,  # the base is checked against the library's weight hash first, then folded once
            )
            t.object_name = cards[name]["object"]
            own = t.net.regressor.base
            if weights_hash(own) != lib.base.weights_sha256:
                raise TrackerError(
                    f"{lib.folder(name)}: its Regressor's base is not the library's ({lib.base.describe()}); "
                    f"the folder was changed after it was added"
                )
            if base is None:
                base = own
            t.net.regressor.base = base  # one instance: one copy of the weights, whatever the objects known
            trackers[name] = t
        threshold = presence_threshold
        if threshold is None:
            threshold = max(float(c.get("presence", {}).get("threshold", 0.5)) for c in cards.values())
        tracker = cls(trackers, base, heads, lib.base.input_size, threshold, gate_masks, fold=fold)
        tracker.report = report
        return tracker

    def reset(self) -> None:
        for t in self.trackers.values():
            t.reset()

    def presence(self, image: np.ndarray) -> np.ndarray:
        """Every object's presence probability ``(K,)`` for an RGB uint8 image ``(H, W, 3)``."""
        return self.presence_maps(image)[0]

    @torch.no_grad()
    def presence_maps(self, image: np.ndarray) -> tuple[np.ndarray, torch.Tensor]:
        """Every object's presence probability ``(K,)`` and cell logits ``(K, h, w)`` (where each one is)."""
        check_image(image)
        x = torch.tensor(image).permute(2, 0, 1)[None].float().div_(255)
        if tuple(x.shape[-2:]) != self.input_size:
            x = F.interpolate(x, size=self.input_size, mode="area")
        cells = self.heads.cell_logits(self.base(x))
        return self.heads.probabilities(cells)[0].numpy(), cells[0]

    def track(self, image: np.ndarray, dt: float = 1.0) -> list[PoseEstimate]:
        """One :class:`PoseEstimate` per object found in an RGB uint8 image ``(H, W, 3)``."""
        from mfpose.library import object_region

        t0 = time.perf_counter()
        probs, cells = self.presence_maps(image)
        ms = {"presence": 1000 * (time.perf_counter() - t0)}
        self.last_presence = {name: float(p) for name, p in zip(self.trackers, probs)}
        found = []
        for k, (name, p) in enumerate(zip(self.trackers, probs)):
            t = self.trackers[name]
            if p < self.presence_threshold:
                t.reset()  # out of view: its filter restarts when it comes back
                continue
            region = object_region(cells[k], image.shape[:2]) if self.gate_masks else None
            est = t.update(image, dt, region=region)
            est.object = name
            est.signals["presence"] = float(p)
            ms[name] = est.latency_ms["total"]
            if not est.lost:
                found.append(est)
        ms["total"] = 1000 * (time.perf_counter() - t0)
        self.last_latency_ms = ms
        return found


def spun(pose: np.ndarray, deg: float) -> np.ndarray:
    """``pose`` ``(7,)`` turned by ``deg`` about the object's own z axis (a mug's or pitcher's axis).

    >>> bool(np.allclose(spun(np.array([1.0, 2, 3, 0, 0, 0, 1]), 90), [1, 2, 3, 0, 0, np.sqrt(0.5), np.sqrt(0.5)]))
    True
    """
    return pose_compose(pose, np.r_[0.0, 0.0, 0.0, rotvec_to_quat([0.0, 0.0, np.radians(deg)])])


@contextmanager
def members_seen(net: nn.Module | None):
    """While open, the unit quaternions ``(heads, B, 4)`` that the members of ``net``'s orientation ensemble
    (a Regressor trained with ``members`` > 1) give, one entry per call, in the yielded list; nothing for
    ``None``, a single orientation sibling or an exported network."""
    from mfpose.regressor.siblings import SiblingEnsemble

    seen: list[torch.Tensor] = []
    ensemble = getattr(getattr(net, "regressor", None), "orientation", None)
    if not isinstance(ensemble, SiblingEnsemble) or not ensemble.rotation:
        yield seen
        return
    outputs: list[torch.Tensor] = []
    hooks = [m.register_forward_hook(lambda _m, _i, out: outputs.append(out)) for m in ensemble.members]
    try:
        yield seen
    finally:
        for h in hooks:
            h.remove()
    heads = len(ensemble.members)
    seen.extend(torch.stack(outputs[i : i + heads]) for i in range(0, len(outputs) - heads + 1, heads))


def members_spread_deg(members: list[torch.Tensor]) -> float:
    """The largest angle (deg) between a member's rotation and the members' chordal mean, in the first call
    :func:`members_seen` recorded (first image); ``inf`` when none was recorded or its outputs are not
    quaternions."""
    if not members or members[0].shape[-1] != 4:
        return float("inf")
    q = F.normalize(members[0][:, 0].double(), dim=-1)  # (heads, 4)
    q = q * torch.where((q * q[:1]).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    mean = F.normalize(q.sum(0), dim=-1)
    return float(torch.rad2deg(2 * torch.arccos((q @ mean).abs().clamp(max=1))).max())


def _example_image(size: tuple[int, int]) -> torch.Tensor:
    """The fixed random image ``(1, 3, H, W)`` that :func:`~mfpose.backbones.inference_copy` checks its copies on."""
    return torch.rand(1, 3, *size, generator=torch.Generator().manual_seed(0))


def check_image(image) -> None:
    """A :class:`TrackerError` unless ``image`` is an RGB uint8 array ``(H, W, 3)``."""
    if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8):
        raise TrackerError(
            f"an image must be RGB uint8 (H, W, 3), got {getattr(image, 'dtype', type(image))} "
            f"{getattr(image, 'shape', '')}"
        )


def _parts_touching(mask: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The 8-connected parts of a bool ``mask`` that overlap ``region`` (both ``(h, w)``); all of it when none does."""
    import cv2

    _, parts = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    touching = np.unique(parts[mask & region])
    if not len(touching):  # the presence map points elsewhere: the Segmenter's mask stands as it is
        return mask
    return np.isin(parts, touching)


def _resized_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A bool mask ``(h, w)`` at ``size`` ``(H, W)`` (nearest), itself when it is that size already."""
    import cv2

    if mask.shape == tuple(size):
        return mask
    return cv2.resize(mask.astype(np.uint8), size[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)


def _lap(ms: dict, stage: str, t: float) -> float:
    now = time.perf_counter()
    ms[stage] = 1000 * (now - t)
    return now


def _load_segmenter(run: Path):
    if not (run / "segmenter" / "checkpoint.pt").is_file():
        raise TrackerError(f"{run}: no Segmenter (segmenter/checkpoint.pt); train it or track without --segment")
    try:
        from mfpose.segmenter import Segmenter
    except ImportError:
        raise TrackerError(
            "this installation of mfpose has no mfpose.segmenter module to load the Segmenter with"
        ) from None
    try:
        segmenter = Segmenter.load(run)
    except (ValueError, RuntimeError, OSError) as e:  # the Segmenter's own one-sentence errors
        raise TrackerError(str(e)) from None
    segmenter.model.eval()
    return segmenter


def _load_refiner(run: Path, stages: Path, cfg):
    """The refiner of the object model at ``RUN/model`` or the run's shared group's ``model``."""
    from mfpose.model.object_model import ModelError
    from mfpose.refine import Refiner

    folder = next((f for f in (run / "model", stages / "model") if (f / "model.json").is_file()), None)
    if folder is None:
        raise TrackerError(
            f"{run}: no object model to refine with (model/model.json); build one with `mfpose model build` "
            f"or `mfpose pipeline run --refine`"
        )
    try:
        return Refiner.load(folder, cfg)
    except ModelError as e:
        raise TrackerError(str(e)) from None


def run_refine_config(run: Path):
    """The refiner settings a pipeline run refined with (``RUN/refine/metrics.json`` ``config``: what its refine
    stage used, the spin search chosen on val; else ``RUN/config.json``'s resolved ``refine``), else the cpu
    profile's: tracking a run refines as its evaluation did."""
    from mfpose.config import RefineConfig

    used, record = Path(run) / "refine" / "metrics.json", Path(run) / "config.json"
    if used.is_file():
        record, settings = used, read_json_object(used, TrackerError).get("config")
    else:
        resolved = read_json_object(record, TrackerError).get("resolved") if record.is_file() else None
        settings = resolved.get("refine") if isinstance(resolved, dict) else None
    if not isinstance(settings, dict):
        return RefineConfig()
    try:
        return RefineConfig.from_json(settings)
    except (TypeError, ValueError) as e:
        raise TrackerError(f"{record}: its refine settings do not read ({e})") from None


def _same_base(a: nn.Module, b: nn.Module) -> bool:
    """Whether two backbones are one network: same cut, same weights and batch-norm statistics."""
    if (getattr(a, "name", None), getattr(a, "end", None)) != (getattr(b, "name", None), getattr(b, "end", None)):
        return False
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _read_config(reg_dir: Path) -> dict:
    """The Regressor's ``config.json`` (its training ``data`` and ``image_size``); empty when unreadable."""
    try:
        doc = read_json_object(reg_dir / "config.json")
    except ValueError:
        return {}
    size = doc.get("image_size")
    if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int and v > 0 for v in size)):
        doc.pop("image_size", None)  # older runs did not record it; the training dataset may still say
    return doc


def _training_data(run_config: dict):
    """The Regressor's training dataset if it is still there and readable, else None."""
    from mfpose.data.dataset import Dataset, DatasetError

    data = run_config.get("data")
    try:
        return Dataset.load(data) if isinstance(data, str) and Path(data).is_dir() else None
    except DatasetError:
        return None


def _camera(data, trained_on):
    """The camera model of ``data``, else of the Regressor's training dataset ``trained_on``, else None."""
    from mfpose.data.dataset import Dataset, DatasetError
    from mfpose.tracker.overlay import CameraModel

    if data is None:
        return None if trained_on is None else CameraModel.from_dataset(trained_on)
    try:
        return CameraModel.from_dataset(Dataset.load(data))
    except DatasetError as e:
        raise TrackerError(str(e)) from None


__all__ = [
    "Tracker",
    "LibraryTracker",
    "PoseEstimate",
    "PoseNet",
    "SegmenterNet",
    "TrackerError",
    "STAGES",
    "check_image",
    "run_refine_config",
]
