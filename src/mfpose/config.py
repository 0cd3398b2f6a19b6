"""Typed configuration, declared in one place and saved beside every output so it can be reproduced."""

from __future__ import annotations

import functools
import json
import types
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Literal, Union, get_args, get_origin, get_type_hints

from mfpose.io import write_json


@dataclass(frozen=True)
class Range:
    """Bounds of a numeric setting, checked when a config is built: ``low <= value <= high``
    (``open_low`` / ``open_high``: strict)."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False

    def problem(self, value) -> str | None:
        """What is wrong with ``value`` (``None``: nothing)."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "it must be a number"
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return f"it must be {'above' if self.open_low else 'at least'} {self.low:g}"
        if self.high is not None and (value >= self.high if self.open_high else value > self.high):
            return f"it must be {'below' if self.open_high else 'at most'} {self.high:g}"
        return None


Count = Annotated[int, Range(1)]  # steps, sizes, copies: at least one
Natural = Annotated[int, Range(0)]
NonNegative = Annotated[float, Range(0)]
Positive = Annotated[float, Range(0, open_low=True)]
Fraction = Annotated[float, Range(0, 1)]
Profile = Literal["tiny", "cpu", "thesis"]
Setting = Literal["sol", "mol"]
Backbone = Literal["efficientnet_lite0", "vgg16"]
Loss = Literal["mse+mse", "mse+quatdif"]
PipelineProfile = Literal["tiny", "cpu", "thesis", "demo"]
PipelineInput = Literal["baseline", "segmented", "pasted"]
RegressorInput = Literal["raw", "segmented"]
Architecture = Literal["vggsibs", "unified"]
RotationHead = Literal["quat", "6d", "9d"]
OrientationInit = Literal["mean", "random"]
Pick = Literal["outline", "features"]
MaskSource = Literal["auto", "segmenter", "labeler"]
RegressorSplit = Literal["thesis", "positions"]
CamClass = Literal["top", "label"]
CamVersus = Literal["auto", "none", "noclass"]
SegmenterModel = Literal["fast", "faithful"]


@functools.cache
def _hints(cls) -> dict:
    return get_type_hints(cls, include_extras=True)


def _parts(hint) -> tuple:
    """The members of a union (``X | None``), or the hint itself."""
    return get_args(hint) if get_origin(hint) in (Union, types.UnionType) else (hint,)


def _problem(hint, value) -> str | None:
    """What is wrong with ``value`` for a field declared ``hint`` (Literal choices, Annotated ranges)."""
    parts = _parts(hint)
    if value is None:
        return None if type(None) in parts else "it must be given"
    for t in parts:
        if get_origin(t) is Literal:
            return None if value in get_args(t) else f"choose from {', '.join(map(str, get_args(t)))}"
        if get_origin(t) is Annotated:
            ranges = [m for m in t.__metadata__ if isinstance(m, Range)]
            return next((p for p in (r.problem(value) for r in ranges) if p), None)
    return None


class _Settings:
    """What every settings dataclass shares: JSON round trips and the named size profiles.

    ``to_json`` is ``asdict``; ``from_json`` ignores keys it does not know (configs saved by older
    versions) and turns JSON lists back into the tuples the fields declare. ``_profile`` builds the
    named profile with ``overrides`` on top (``None`` values ignored, unknown names refused).
    """

    KIND = "settings"  # the name in error messages: "unknown labeler profile ..."
    MODEL_FIELDS: tuple[str, ...] = ()  # fields that define a trained model (``model_key``)

    def __post_init__(self):
        """Refuse a value outside its field's ``Literal`` choices or ``Range``, naming the setting."""
        hints = _hints(type(self))
        for f in fields(self):
            value = getattr(self, f.name)
            problem = _problem(hints[f.name], value)
            if problem:
                raise ValueError(f"{self.KIND} setting {f.name} = {value!r}: {problem}")

    def to_json(self) -> dict:
        return asdict(self)

    def model_key(self) -> dict:
        """The fields a checkpoint must agree on to be resumed or used."""
        d = self.to_json()
        return {k: d[k] for k in self.MODEL_FIELDS}

    @classmethod
    def from_json(cls, d: dict):
        known = {f.name: f for f in fields(cls)}
        cfg = cls(**{k: v for k, v in d.items() if k in known})
        for name, f in known.items():
            value = getattr(cfg, name)
            if isinstance(value, list) and "tuple" in str(f.type):
                setattr(cfg, name, tuple(value))
        return cfg

    @classmethod
    def _profile(cls, name: str, profiles: dict[str, dict], overrides: dict):
        if name not in profiles:
            raise ValueError(f"unknown {cls.KIND} profile {name!r}; choose from {', '.join(profiles)}")
        names = {f.name for f in fields(cls)}
        unknown = [k for k in overrides if k not in names]
        if unknown:
            raise ValueError(f"{cls.__name__} has no setting {unknown[0]!r}")
        return cls(profile=name, **{**profiles[name], **{k: v for k, v in overrides.items() if v is not None}})


@dataclass
class CollectConfig(_Settings):
    """Settings of ``mfpose collect sim`` (SPEC §3, §12).

    ``grid`` is ``"POSITIONSxROTATIONS"``; positions fill a conical grid of 3 depths x 3 x 3 from the
    camera (27) or the first N of it; ``rotation_range_deg`` bounds each Euler angle of the per-target
    rotations around the nominal "presenting" orientation. Noise is the standard deviation of a
    Gaussian on position (mm) and on a rotation vector (deg). ``hz > 0`` records continuously while
    moving at ``joint_speed`` rad/s, instead of one frame per reached target.

    Varied training rounds (thesis §5.3.1): ``training_grasps`` distinct grasps and
    ``training_environments`` settings (the wall and turned, re-textured variants of it; never the
    room) over ``max(training_grasps, training_environments)`` training rounds per object, each visiting
    a seeded ``targets_per_round`` of the grid's targets (all by default), so the robot time can be held
    equal; test2 and test2_bg rounds keep the whole grid. The defaults are the thesis' two rounds.

    ``noclass_grasps`` (issue 14, gripper evidence): each setting's noclass round becomes one round per
    object with the empty gripper closed as that object's grasp closes it, each visiting ``1/len(objects)``
    of the targets (the same robot time). Then the gripper's look (the fingers' opening) no longer tells
    an object from the empty hand, in SOL or MOL.

    ``extra_objects`` (a test set for object libraries, ``mfpose library evaluate``): in every round, that
    many of the collection's other objects stand on a table in view, at known poses (``extras.csv``), and
    every object's visible pixels go to ``gt_objects/``. The held object's frames and labels are as
    without; the extras' are evaluation only.

    ``robot_masks`` (simulation, evaluation only; issue 14, gripper evidence): the robot's visible
    pixels in every frame go to ``gt_robot/``, for measuring what the networks take from the gripper
    (``benchmarks/gripper_painted_errors.py``). The frames are as without.
    """

    objects: list[str] = field(default_factory=lambda: ["mug", "pitcher", "remote"])
    image_size: tuple[int, int] = (240, 427)
    seed: int = 0
    grid: str = "27x9"
    rotation_range_deg: Annotated[float, Range(0, 180)] = 40.0
    backgrounds: str | None = None
    test2_backgrounds: str | None = None
    noise_d_mm: NonNegative = 0.0
    noise_d_deg: NonNegative = 0.0
    noise_e_mm: NonNegative = 0.0
    noise_e_deg: NonNegative = 0.0
    hz: NonNegative = 0.0
    joint_speed: Positive = 1.0
    split_fractions: tuple[float, float, float] = (0.75, 0.10, 0.15)
    jpeg_quality: Annotated[int, Range(1, 100)] = 95
    training_grasps: Annotated[int, Range(1, 7)] = 2
    training_environments: Annotated[int, Range(1, 5)] = 1
    targets_per_round: Annotated[int, Range(1)] | None = None
    noclass_grasps: bool = False
    extra_objects: Natural = 0
    robot_masks: bool = False

    KIND = "collect"

    def __post_init__(self):
        super().__post_init__()
        if not self.objects:
            raise ValueError("collect setting objects is empty: name at least one object")
        for name in self.objects:  # names become folders (images/<object>/...): plain names only
            if not name or name == "noclass" or not all(c.isalnum() or c in "_-" for c in name):
                raise ValueError(
                    f"collect setting objects: {name!r} is not an object name (letters, digits, _ and -; not noclass)"
                )
        self.grid_shape  # noqa: B018  (validates the grid)
        if self.extra_objects >= len(self.objects):
            raise ValueError(
                f"collect setting extra_objects = {self.extra_objects}: the extras are the collection's other objects; "
                f"with {len(self.objects)} object(s) at most {len(self.objects) - 1}"
            )

    @property
    def grid_shape(self) -> tuple[int, int]:
        try:
            n_pos, n_rot = (int(v) for v in self.grid.lower().split("x"))
        except ValueError:
            raise ValueError(f"--grid {self.grid!r} must be POSITIONSxROTATIONS, e.g. 27x9") from None
        if not (1 <= n_pos <= 27 and n_rot >= 1):
            raise ValueError(f"--grid {self.grid!r}: positions must be 1..27 and rotations at least 1")
        return n_pos, n_rot


def save_config(path: Path, config) -> None:
    write_json(path, config.to_json())


def load_config(path: Path, cls):
    return cls.from_json(json.loads(Path(path).read_text()))


def parse_image_size(text: str) -> tuple[int, int]:
    """``"240x427"`` -> ``(240, 427)`` (height x width)."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"image size {text!r} must be HEIGHTxWIDTH, e.g. 240x427") from None
    if h < 16 or w < 16:
        raise ValueError(f"image size {text!r} is too small (at least 16x16)")
    return h, w


@dataclass
class LabelerConfig(_Settings):
    """Settings of the Approximate Labeler (SPEC §4, thesis §3.3, §4.3.1, Algorithm 1).

    Training: a GAP-HiRes head (two biased 3x3 convs with ReLU, a 1x1 conv to the classes, global
    average pooling) on ``backbone`` cut at ``backbone_end``; SGD with Nesterov momentum, ``lr``
    decayed exponentially to ``lr * lr_final_fraction`` over ``iterations``, weight decay, random
    scale / pad-crop / mirror. ``image_size`` is the classifier's input (``None``: the dataset's).
    ``feature_cache`` (with a frozen backbone): the backbone's features of ``augment_copies`` augmented
    copies of each image are computed once and the head trains on them (the same model and the same
    augmentations, a finite sample of them; far cheaper steps), as the Regressor's ``feature_cache``.
    Off, or with a fine-tuned backbone, every step augments afresh (the thesis).

    Algorithm 1 constants (the thesis' values are the defaults): ``cam_threshold`` 0.35,
    ``csm_std_factor`` 4 (threshold = mean + 4 std of |CSM|), ``csm_blur_kernel`` 5,
    ``close_kernel`` 3 x ``close_iterations`` 2, ``bg_threshold`` 0.20, ``min_mask_pixels`` 200.
    ``full_resolution_cams`` runs the classifier on the dataset image scaled by ``cam_scale`` at
    labelling time instead of at ``image_size`` (thesis §5.3.2). ``kinematic_prior`` keeps
    foreground seeds within ``prior_radius_m`` of the object's position projected from the robot's
    pose and makes everything beyond ``prior_bg_factor`` radii background. ``cam_versus``: the CAM and
    CSM are of the class's logit (``none``, the thesis) or of its margin over noclass's (``noclass``):
    softmax logits hold a term shared by every class (the gripper, in every frame), which only the
    margin cancels; ``auto`` takes the margin with several objects (MOL) and the logit in SOL.

    Profiles: ``tiny`` (tests, seconds), ``cpu`` (this 2-core machine), ``thesis`` (the paper).
    """

    profile: Profile = "cpu"
    setting: Setting = "sol"  # sol: object vs noclass; mol: every object + noclass
    object: str | None = None
    backbone: Backbone = "efficientnet_lite0"
    backbone_end: str = "stride16"
    pretrained: bool = True
    weights: str | None = None
    freeze_backbone: bool = True
    feature_cache: bool = True  # with a frozen backbone: train the head on cached features of augmented copies
    augment_copies: Count = 4
    head_channels: tuple[int, int] = (256, 256)
    image_size: tuple[int, int] | None = None
    train_splits: tuple[str, ...] = ("train",)
    eval_splits: tuple[str, ...] = ("val", "test", "test2")
    label_splits: tuple[str, ...] = ("train", "val", "test")
    # GAP over a 15x27 map dilutes a small object: SGD sits on a plateau for ~500 steps (the remote: loss
    # 0.69 after 300). Cached frozen features make 1500 steps cheaper than 300 uncached ones were.
    iterations: Count = 1500
    batch_size: Count = 16
    lr: Positive = 1e-2
    lr_final_fraction: Annotated[float, Range(0, 1, open_low=True)] = 0.1
    momentum: Fraction = 0.9
    weight_decay: NonNegative = 1e-4
    scale_range: tuple[float, float] = (0.8, 1.2)
    pad_fraction: NonNegative = 0.1
    mirror: bool = True
    balanced_classes: bool = True
    seed: int = 0
    checkpoint_every: Count = 250
    # Algorithm 1
    cam_class: CamClass = "top"  # "top": the highest scoring class (thesis); "label": the frame's known class
    cam_versus: CamVersus = "auto"
    cam_threshold: Fraction = 0.35
    csm_std_factor: NonNegative = 4.0
    csm_blur_kernel: Count = 5
    csm_blur_before_threshold: bool = False  # True: the thesis pseudocode's order (blur, then threshold)
    close_kernel: Count = 3
    close_iterations: Natural = 2
    bg_threshold: Fraction = 0.20
    fg_seed_erode: Natural = 2  # erode the definite-foreground seeds by this many pixels (0: the thesis, no erosion)
    grabcut_iterations: Count = 5
    grabcut_margin: Natural | None = 16  # GrabCut on the box around the non-background seeds + margin (None: all)
    min_mask_pixels: Natural = 200
    full_resolution_cams: bool = False
    cam_scale: Positive = 1.0
    kinematic_prior: bool = False
    prior_radius_m: Positive = 0.12
    prior_bg_factor: Annotated[float, Range(1)] = 2.0

    KIND = "labeler"
    # fields that define the trained model: a checkpoint must agree on them to be resumed or used
    MODEL_FIELDS = ("setting", "object", "backbone", "backbone_end", "head_channels")

    @classmethod
    def for_profile(cls, name: str, **overrides) -> LabelerConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` applied."""
        profiles = {
            "tiny": dict(
                head_channels=(32, 32),
                iterations=30,
                batch_size=8,
                lr=2e-2,
                checkpoint_every=10,
                min_mask_pixels=8,
                augment_copies=2,
            ),
            # efficientnet's stride-16 CAM spreads wider than the thesis' VGG hi-res one: at 0.35 its spotlight
            # takes in the floor around the object (mug IoU 0.51); 0.75 keeps it on the object (0.84 on 40 mug frames)
            "cpu": dict(cam_threshold=0.75),
            "thesis": dict(
                backbone="vgg16",
                backbone_end="conv5_3_hires",
                freeze_backbone=False,
                head_channels=(1024, 1024),
                image_size=(240, 427),
                iterations=4000,
                batch_size=32,
                lr=5e-5,
                checkpoint_every=250,
                feature_cache=False,
            ),
        }
        if overrides.get("backbone") and not overrides.get("backbone_end"):  # that backbone's sharp-CAM cut
            cut = {"vgg16": "conv5_3_hires", "efficientnet_lite0": "stride16"}.get(overrides["backbone"])
            overrides = {**overrides, "backbone_end": cut}  # None (unknown backbone): the profile's
        return cls._profile(name, profiles, overrides)


PROFILES = get_args(Profile)


@dataclass
class PosedLabelerConfig(_Settings):
    """Settings of the posed Labeler (:mod:`mfpose.model.posed_masks`): masks of a posed sequence that has
    no noclass frames (a BOP scene, a hand-held sequence), from the poses and colour alone.

    ``radius_m``: the object lies within this distance of its frame's origin (the prior; half its longest
    side is enough). A voxel of ``voxel_mm`` is the object's when its ``quantile`` over the views that see
    it (at least ``min_views``) of ``P(object | colour)`` is at least ``threshold``; the colour model
    (``bins`` per channel) starts from the prior's ``core`` against its ring out to ``ring`` radii, then
    ``iterations`` times from the hull's projections against the ring beyond them (``margin_px``). The
    masks are the hull's projections closed by ``close_px``. ``source``: ``auto`` uses the dataset's own
    training masks (``DATA/masks/``, ``mfpose import bop --masks dataset|rendered``) when it has them,
    else carves; ``carve`` always carves. ``splits``: the frames whose poses carve and whose masks are
    written (never the test splits: their poses are what is evaluated).
    """

    profile: Profile = "cpu"
    object: str | None = None
    source: Literal["auto", "carve"] = "auto"
    splits: tuple[str, ...] = ("train", "val")
    radius_m: Positive = 0.13  # a hand-sized object (LM-O's driller, 26 cm across)
    voxel_mm: Positive = 5.0
    bins: Annotated[int, Range(2, 64)] = 16
    quantile: Fraction = 0.2
    threshold: Fraction = 0.5
    core: Positive = 0.5
    ring: Annotated[float, Range(1, open_low=True)] = 2.5
    iterations: Natural = 2
    margin_px: Natural = 5
    close_px: Natural = 7
    min_views: Count = 3

    KIND = "posed labeler"

    @classmethod
    def for_profile(cls, name: str, **overrides) -> PosedLabelerConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        profiles = {"tiny": dict(voxel_mm=10.0), "cpu": dict(), "thesis": dict(voxel_mm=3.0)}
        return cls._profile(name, profiles, overrides)


@dataclass
class LibraryConfig(_Settings):
    """Settings of an object library (:mod:`mfpose.library`): how ``mfpose library add`` trains an object's
    presence head and when the library's tracker calls an object present.

    The presence head is one logistic unit on each cell of the shared base's feature map of the raw image
    (:mod:`mfpose.library.presence`). It learns from ``splits`` of the run's dataset, ``max_frames`` at the
    most (spread evenly), with the run's Labeler masks saying which cells are the object: the cells the
    mask covers against cells drawn from the rest of every frame (the object's own, the noclass and the
    other objects' frames) and each frame's highest-scoring such cells, with an L2 penalty ``l2`` on the
    standardised features and ``steps`` L-BFGS steps. An image's probability is a fitted scale and offset
    of its best cell. At run time an object is present when its head gives at least ``presence_threshold``
    and its Segmenter's mask is not lost (the single-object tracker's test).

    ``paste_backgrounds`` (a folder of photos): the unit also learns from ``paste_copies`` copies of every
    object frame with the object, cut out by the run's Labeler masks, pasted on the photos, against as
    many photos alone, so that it sees the object on other backgrounds than the training room's.
    """

    profile: Profile = "cpu"
    splits: tuple[str, ...] = ("train", "val")
    max_frames: Count = 3000
    l2: NonNegative = 1e-3
    steps: Count = 200
    presence_threshold: Fraction = 0.5
    paste_backgrounds: str | None = None
    paste_copies: Count = 2
    seed: int = 0

    KIND = "library"

    @classmethod
    def for_profile(cls, name: str, **overrides) -> LibraryConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        profiles = {"tiny": dict(max_frames=200, steps=50), "cpu": dict(), "thesis": dict(max_frames=20000)}
        return cls._profile(name, profiles, overrides)


@dataclass
class RegressorConfig(_Settings):
    """Settings of ``mfpose regress train`` (thesis §4.3.3, SPEC §6); ``for_profile`` fills the sizes.

    ``feature_cache``: with a frozen pretrained base, compute its features once for ``augment_copies``
    colour/spatially augmented copies of every training image and train the siblings on those (the
    ``cpu`` profile; the same augmentations, a finite sample of them). Off: two passes through the
    base every step, as in the thesis. ``split``: ``thesis`` keeps the dataset's random split;
    ``positions`` re-splits the training rounds by whole grid positions, so no test pose sits on a
    training grid position. ``paste_backgrounds`` (segment-and-paste, thesis §5.3.5): train on the
    segmented images of ``segmented_dir`` pasted on random crops of the photos in that folder, cut out
    by the masks of ``paste_masks`` (``<image path>.png``, object = 255; default: the non-black
    pixels), and evaluate / run on raw images (``input`` raw), so no Segmenter is needed at runtime.
    ``rendered_views``: a dataset of the object model's renders (``mfpose model views``) trained on with
    the training frames, as they are (on black for a segmented input, on photos for a raw one).
    ``heads``: a deep ensemble sharing the base (:class:`mfpose.regressor.siblings.SiblingEnsemble`);
    the base runs once, each head adds its siblings' time. ``members``: the same with runs trained
    apart, each on its own data (:mod:`mfpose.regressor.merge`).
    """

    profile: Profile = "cpu"
    objects: str = "mug"  # one object name, or "all"
    input: RegressorInput = "raw"
    segmented_dir: str | None = None
    paste_backgrounds: str | None = None
    paste_masks: str | None = None
    loss: Loss = "mse+quatdif"
    backbone: Backbone = "efficientnet_lite0"
    base_end: str | None = None  # default per backbone: vgg16 pool3, efficientnet_lite0 stride16
    pretrained: bool = True
    weights: str | None = None
    architecture: Architecture = "vggsibs"
    rotation_head: RotationHead = "quat"
    orientation_end: str | None = None  # an earlier base layer for the orientation sibling (e.g. stride8)
    dropout: Annotated[float, Range(0, 1, open_high=True)] = 0.25  # the thesis' keep probability 0.75
    orientation_init: OrientationInit = (
        "mean"  # mean: the rotation head starts at the training mean rotation; random: the thesis
    )
    width: Count = 128
    split: RegressorSplit = "thesis"
    image_scale: Positive = 1.0
    iterations: Count = 1500
    batch_size: Count = 32
    lr_position: Positive = 1e-3
    lr_orientation: Positive = 5e-4
    lr_final_fraction: Annotated[float, Range(0, 1, open_low=True)] = 1.0  # < 1: both rates decay to this fraction
    feature_cache: bool = True
    augment_copies: Count = 4
    orientation_crop: Natural = 0  # > 0: the orientation sibling sees an object-centred crop of this many pixels
    crop_extent: Positive = 0.30  # the crop's width in metres at the object's depth
    crop_jitter: NonNegative = 0.10  # training: shift/scale of the crop window, as a fraction of it
    # the orientation sibling learns rotations along each object's viewing ray, turned back at inference
    # (regressor.crop: a crop hides where in the image, so which ray, the object was seen along)
    allocentric: bool = False
    # > 0: each augmented copy as seen by the camera turned about its centre, its label with it (exact:
    # data.augment.turn_camera): a roll about the optical axis by up to rotate_deg (the image turns about the
    # principal point), a tilt and a pan by up to pan_tilt_deg each (the object moves across the image)
    rotate_deg: Annotated[float, Range(0, 180)] = 0.0
    pan_tilt_deg: Annotated[float, Range(0, 45)] = 0.0
    # > 0: and the object up to 1 + zoom times nearer or farther along its ray (to first order:
    # data.augment.move_along_ray), so that the position sibling sees depths between the training ones
    zoom: Annotated[float, Range(0, 1)] = 0.0
    camera_effects: Fraction = 0.0  # real photographs: blur, noise, JPEG, lighting, each with this probability
    occluders: Natural = 0  # real clutter: up to this many patches of other frames pasted over the object
    rendered_views: str | None = None
    heads: Count = 1  # > 1: an ensemble of sibling pairs on the one base, each its own init; the pose is their mean
    # > 1: that many runs trained apart (seeds seed, seed + 1, ...; each its own augmented cache) in
    # RUN/members/<k>, merged into one model of heads x members sibling pairs (regressor.merge)
    members: Count = 1
    checkpoint_every: Count = 250
    seed: int = 0
    threads: Count = 2

    KIND = "regressor"

    @classmethod
    def for_profile(cls, profile: str, **overrides) -> RegressorConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        profiles = {
            "tiny": dict(iterations=30, batch_size=8, augment_copies=1, width=16, checkpoint_every=10),
            "cpu": dict(iterations=1500, batch_size=32, augment_copies=4),
            "thesis": dict(iterations=15000, batch_size=32, feature_cache=False, backbone="vgg16", width=256),
        }
        return cls._profile(profile, profiles, overrides)

    @property
    def end(self) -> str:
        return self.base_end or {"vgg16": "pool3", "efficientnet_lite0": "stride16"}[self.backbone]


PIPELINE_PRESETS = {  # pipeline profiles beyond PROFILES: (stage profile, stage overrides)
    "demo": (
        "cpu",
        {
            "labeler": dict(iterations=600, image_size=(120, 213), checkpoint_every=100),
            "segmenter": dict(iterations=300, image_size=(120, 213), checkpoint_every=100),
            "regressor": dict(iterations=600, augment_copies=2, image_scale=0.5),
        },
    ),
}


@dataclass
class PipelineConfig(_Settings):
    """One experiment of ``mfpose pipeline run`` (SPEC §7, §12): which stages run, with what.

    ``input``: ``baseline`` (the Regressor on raw images; no Labeler or Segmenter), ``segmented``
    (it trains and runs on the Segmenter's output), or ``pasted`` (it trains on segmented objects
    pasted on random crops of the photos in ``paste_backgrounds`` and runs on raw images, thesis
    §5.3.5). A dataset without noclass frames (a BOP scene, a hand-held sequence) is labelled by the posed
    Labeler (:class:`PosedLabelerConfig`, overrides in ``posed_labeler``). ``setting``: the Labeler and
    Segmenter's classes (``sol``: ``object`` vs noclass;
    ``mol``: every object); ``object``: the Regressor's object, or ``all`` (MOL only; default: the
    dataset's only object, or ``all`` for MOL). ``refine``: also build the object model and refine the
    Regressor's poses with it (:mod:`mfpose.refine`). ``rendered_views``: also build the model and
    train the Regressor with this many renders of it, turned up to ``rendered_views_deg`` from the
    training orientations (:mod:`mfpose.model.views`). ``labeler`` / ``segmenter`` / ``regressor`` /
    ``model`` / ``refiner``: overrides of any field of that stage's config. ``profile``: a stage
    profile (``tiny``, ``cpu``, ``thesis``) or ``demo`` (``cpu`` cut down so that ``mfpose demo`` finishes in minutes).
    """

    profile: PipelineProfile = "cpu"
    setting: Setting = "sol"
    object: str | None = None
    input: PipelineInput = "segmented"
    loss: Loss = "mse+quatdif"
    paste_backgrounds: str | None = None
    seed: int = 0
    refine: bool = False
    rendered_views: Natural = 0
    rendered_views_deg: Annotated[float, Range(0, 180)] = 30.0
    labeler: dict = field(default_factory=dict)
    posed_labeler: dict = field(default_factory=dict)
    segmenter: dict = field(default_factory=dict)
    regressor: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)
    refiner: dict = field(default_factory=dict)

    KIND = "pipeline"
    STAGES = ("labeler", "posed_labeler", "segmenter", "regressor", "model", "refiner")

    def __post_init__(self):
        super().__post_init__()
        if (self.input == "pasted") != bool(self.paste_backgrounds):
            raise ValueError("input 'pasted' and --paste-backgrounds DIR go together")
        if self.setting == "sol" and self.object == "all" and self.input != "baseline":
            raise ValueError(
                "the SOL setting trains one object's Labeler and Segmenter; use --setting mol for --object all"
            )
        if self.refine and (self.input == "baseline" or self.object == "all"):
            raise ValueError(
                "--refine builds one object's model from the Labeler's masks and refines against the Segmenter's: "
                "it needs --segmented or --paste-backgrounds and one object"
            )
        if self.rendered_views and (self.input == "baseline" or self.object == "all"):
            raise ValueError(
                "--rendered-views renders one object's model, carved from the Labeler's masks: "
                "it needs --segmented or --paste-backgrounds and one object"
            )

    @property
    def stage_profile(self) -> str:
        """The profile of the stage configs (``demo`` runs ``cpu`` with smaller sizes)."""
        return PIPELINE_PRESETS[self.profile][0] if self.profile in PIPELINE_PRESETS else self.profile

    def overrides(self, stage: str) -> dict:
        """The profile preset's then this config's overrides of ``stage`` (labeler, segmenter, regressor)."""
        preset = PIPELINE_PRESETS[self.profile][1].get(stage, {}) if self.profile in PIPELINE_PRESETS else {}
        return {**preset, **getattr(self, stage)}

    @classmethod
    def from_json(cls, d: dict, where: str = "the pipeline config") -> PipelineConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{where}: unknown setting {unknown[0]!r}; the settings are {', '.join(sorted(names))}")
        for stage in cls.STAGES:
            if not isinstance(d.get(stage, {}), dict):
                raise ValueError(f"{where}: {stage!r} must be a table of {stage} settings")
        return cls(**d)


def read_config_file(path: Path | str) -> dict:
    """The settings in a TOML (``.toml``), YAML (``.yaml``, ``.yml``) or JSON file, as a dict; a saved
    ``RUN/config.json`` gives its ``pipeline`` block. A ``ValueError`` names the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: config file not found")
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise ValueError(f"{path}: a config file must be .toml, .yaml, .yml or .json")
    try:
        if suffix == ".toml":
            try:
                import tomllib
            except ImportError:  # Python 3.10
                import tomli as tomllib

            d = tomllib.loads(path.read_text())
        elif suffix == ".json":
            d = json.loads(path.read_text())
        else:
            import yaml

            d = yaml.safe_load(path.read_text()) or {}
    except Exception as e:  # noqa: BLE001  (each parser has its own error classes)
        raise ValueError(f"{path}: cannot be parsed ({type(e).__name__}: {str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a table of settings at the top")
    return d.get("pipeline", d) if isinstance(d.get("pipeline"), dict) else d


@dataclass
class SegmenterConfig(_Settings):
    """Settings of the Segmenter (SPEC §5, thesis §3.4, §4.3.2); ``for_profile`` fills the sizes.

    ``model``: ``fast`` (EfficientNet-Lite0 + LR-ASPP head on the ``low_end`` and ``high_end`` maps,
    ``head_channels`` wide) or ``faithful`` (torchvision DeepLabV3-ResNet101). ``finetune`` also
    trains the backbone's last stage (fast: the stride-32 blocks; faithful: ``layer4`` and the ASPP)
    at ``lr_finetune``; the new layers learn at ``lr_new`` (Adam; the thesis: 1e-3 / 1e-4, constant),
    both decayed exponentially to ``lr_final_fraction`` of themselves. ``image_size`` is the network's
    input in training and prediction (``None``: the dataset's); predictions are upsampled to the
    input image. Augmentation, on image and mask together: random scale in ``scale_range``,
    pad by ``pad_fraction`` and crop back, mirror; with probability ``paste_objects`` another frame's
    object pasted at a random place and size (copy-paste); then colour jitter of strength ``colour_jitter``.
    Labels are the Labeler's masks only (``RUN/masks/``) of the frames of ``train_splits``; without
    ``setting`` / ``object`` the Segmenter learns the classes of the run's Labeler.

    Profiles: ``tiny`` (tests, seconds), ``cpu`` (one SOL object in about 10 minutes on 2 cores:
    full resolution, stride-4 detail), ``thesis`` (the paper: faithful, 240x427, batch 8, 15k steps).
    """

    profile: Profile = "cpu"
    model: SegmenterModel = "fast"
    setting: Setting | None = None  # sol: the object vs background; mol: every object; None: the run's Labeler's
    object: str | None = None  # the SOL object; None: the run's Labeler's, or the dataset's only object
    pretrained: bool = True
    weights: str | None = None
    low_end: str = "stride4"
    high_end: str = "stride32"
    head_channels: Count = 128
    finetune: bool = True
    # full resolution: at 120x213 the remote's thin masks blur (IoU test 0.63 / test2 0.54 vs 0.74 / 0.63)
    image_size: tuple[int, int] | None = None
    train_splits: tuple[str, ...] = ("train",)
    iterations: Count = 1000
    batch_size: Count = 8
    lr_new: Positive = 1e-3
    lr_finetune: Positive = 1e-4
    lr_final_fraction: Annotated[float, Range(0, 1, open_low=True)] = 0.1
    scale_range: tuple[float, float] = (0.75, 1.25)
    pad_fraction: NonNegative = 0.1
    mirror: bool = True
    colour_jitter: NonNegative = 0.25
    camera_effects: Fraction = 0.0  # real photographs: blur, noise, JPEG, lighting, each with this probability
    occluders: Natural = 0  # real clutter: up to this many patches of other frames over the object (labels: background)
    # copy-paste: with this probability an image gets another one's object pasted at a random place and size
    paste_objects: Fraction = 0.0
    # balanced: cross-entropy weighted by 1/sqrt(each class's share of the training pixels), so that an object
    # filling 3 % of a real photograph is not drowned by its background (none: the thesis' plain loss)
    class_weights: Literal["none", "balanced"] = "none"
    seed: int = 0
    checkpoint_every: Count = 100

    KIND = "segmenter"
    # fields that define the trained network: a checkpoint must agree on them to be resumed or used
    MODEL_FIELDS = ("model", "setting", "object", "low_end", "high_end", "head_channels", "finetune", "image_size")

    @classmethod
    def for_profile(cls, name: str, **overrides) -> SegmenterConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        profiles = {
            "tiny": dict(
                image_size=None, low_end="stride8", head_channels=16, iterations=12, batch_size=4, checkpoint_every=4
            ),
            "cpu": dict(),
            "thesis": dict(
                model="faithful",
                image_size=(240, 427),
                iterations=15000,
                batch_size=8,
                lr_final_fraction=1.0,
                scale_range=(0.5, 1.5),
                checkpoint_every=500,
            ),
        }
        return cls._profile(name, profiles, overrides)


@dataclass
class ModelConfig(_Settings):
    """Settings of ``mfpose model build``: the self-built object model (a voted visual hull).

    The masks of the ``object``'s frames in ``splits`` and their poses carve a grid of
    ``voxel_mm`` cubes: a voxel is the object's when at least ``vote`` of the views that see it (and at
    least ``min_views`` do) have it inside their mask, each view weighted by 1 over the views looking from
    within about ``direction_kernel_deg`` of its direction (:func:`~mfpose.model.carve.direction_weights`);
    or when the views of one grasp (its rounds in every setting) keep it at ``grasp_vote``, all views at
    ``grasp_floor``, and it lies further than ``hand_radius_m`` from that grasp's gripper
    (:func:`~mfpose.model.carve.grasp_vote`: the hand hides part of the object in every view of a grasp).
    The first pass searches the cube of half side ``search_half_extent_m`` around the object's frame origin.
    ``max_views`` spreads that many views evenly over the frames (all when fewer); they are also indexed for retrieval
    (:mod:`mfpose.model.retrieval`, crops of ``retrieval_size`` pixels). ``mask_source``: whose masks
    carve: ``segmenter`` (the run's Segmenter's predictions on the frames), ``labeler`` (its training
    labels), ``auto`` (the Segmenter's when the run has one, except after the posed Labeler, whose masks
    are a hull's projections or the dataset's own). ``snap_iterations``: GrabCut moves each mask's border onto
    its image's edges first (:func:`~mfpose.model.snap.snap_mask`), and the tracker's masks the same way.
    Profiles: ``tiny`` (tests; the Labeler's masks, not snapped), ``cpu``, ``thesis`` (the same).
    """

    profile: Profile = "cpu"
    object: str | None = None
    splits: tuple[str, ...] = ("train", "val")
    voxel_mm: Positive = 2.0
    # a voxel just outside the object projects into the mask of every view looking through it at the object:
    # votes fall off slowly outside (a box from 40 views: 0.95 at 2 mm, 0.80 at 8 mm), so the vote is strict
    vote: Annotated[float, Range(0, 1, open_low=True)] = 0.95
    # each view votes by 1 / (the views within about this angle of its direction; 0: all alike): the few views
    # across a robot's common line of sight bound the object's depth (seed-0 mug: 6.07 -> 3.89 mm to its mesh)
    direction_kernel_deg: NonNegative = 15.0
    # the robot's hand hides the same part of the object in every view of a grasp, and a vote over all views
    # carves it away: a voxel that some grasp's views keep at grasp_vote stays where all views give it at least
    # grasp_floor (seed-0 pitcher, the hand over its top in one grasp: 6.10 -> 3.32 mm to its mesh; 0: off)
    grasp_vote: Fraction = 0.99
    grasp_floor: Fraction = 0.8
    # a grasp keeps nothing this near its own gripper, whose fingers may be in every one of its masks (the
    # pitcher: 3.32 mm to its mesh at 0, 3.35 at 0.02, 3.94 at 0.05, where one grasp's hand hides the other's)
    hand_radius_m: NonNegative = 0.02
    min_views: Count = 10
    search_half_extent_m: Positive = 0.25
    max_views: Count = 400
    retrieval_size: Count = 96  # side (px) of the views' segmented crops that index them for retrieval
    # the Labeler's masks drop a mug's thin handle in a tenth of the views, so a 0.95 vote carves it away; the
    # Segmenter, trained on all of them, keeps it (benchmarks/RESULTS.md, issue 13: "the handle")
    mask_source: MaskSource = "auto"
    # the masks snapped onto the image's edges by this many GrabCut iterations before they carve, the tracker's the
    # same way before refinement (the card says how; :mod:`mfpose.model.snap`; 0: as they are): the Segmenter's
    # border is soft. Seed-0, three members: every refined split of the mug and the pitcher gains in position and
    # turn (benchmarks/RESULTS.md, "The masks snapped onto the image's edges"); one iteration does what three do
    snap_iterations: Natural = 1
    snap_band_px: Count = 2  # the mask's core eroded by this is the object; a ring twice as wide, maybe background

    KIND = "model"

    @classmethod
    def for_profile(cls, name: str, **overrides) -> ModelConfig:
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        # tiny: the Labeler's masks, as a tests-sized Segmenter does not segment 48x85 images (IoU 0.03)
        # and as they are: a 2 px band is a tenth of a 48x85 image's object
        tiny = dict(voxel_mm=5.0, min_views=3, max_views=60, mask_source="labeler", snap_iterations=0)
        profiles = {"tiny": tiny, "cpu": dict(), "thesis": dict()}
        return cls._profile(name, profiles, overrides)


@dataclass
class RefineConfig(_Settings):
    """Settings of render-and-compare refinement (:mod:`mfpose.refine`).

    Each start pose is refined by ``iterations`` Gauss-Newton steps on SE(3) on a ``crop`` x ``crop``
    window around the mask: the outline of ``vertices`` of the object model's vertices is pulled onto
    the mask's outline (its signed distance transform) and, with ``colour_weight`` > 0, the colours of
    ``points`` visible vertices onto the image's. The starts are the Regressor's pose and the
    ``retrieval`` training poses whose segmented crops look most like the frame (0: none; with
    ``mask_start`` each is moved onto the mask); a retrieved start wins when its score (IoU times colour
    agreement) beats the Regressor's by ``retrieval_margin``. A frame whose IoU is under ``lost_iou`` is
    lost (0.4: 1.4 % of the mug's test2 frames, whose new grasp hides more of it; 0.5 lost 4.2 %).
    """

    profile: Profile = "cpu"
    iterations: Count = 12
    vertices: Count = 6000  # of the model's, projected for the silhouette and its outline
    points: Count = 1500  # of the model's vertices, for the colour term and the colour score
    crop: Count = 96
    colour_weight: NonNegative = 0.0
    # a Gaussian prior on the change from the start, per outline point, as if each point's residual were
    # one pixel for a change of prior_cm or prior_deg: the outline leaves some turns open (a mug's axis)
    prior_cm: Positive = 5.0
    prior_deg: Positive = 10.0
    # off by default: on the seed-0 mug it cost 5x the time and gained nothing (benchmarks/RESULTS.md);
    # the features do not rank the right view first, and the score cannot tell the views apart
    retrieval: Natural = 0
    retrieval_margin: Fraction = 0.1  # how much higher a retrieved start must score than the given pose's
    # also start from the given pose moved onto the mask: the ray through its centre, at the depth whose
    # silhouette is as large as the mask (a Regressor that memorised a few real positions is far off)
    mask_start: bool = False
    # a mask start further in depth than this factor either way from the given pose is dropped: on a poor mask
    # (a fragment, a neighbour) the area ratio sends it metres away (the LM-O duck: 63 cm mean without it)
    mask_start_depth_ratio: Annotated[float, Range(1)] = 1.5
    # the tracker: the Regressor's orientation crop follows the better position where it moves beyond the
    # training jitter: the mask's centre before refinement, the refined position after (that start refined
    # too, the better scoring kept); a new grasp puts the Regressor's position, and its crop, 4 cm off
    # (benchmarks/RESULTS.md, issue 13, "the orientation crop follows")
    recrop: bool = False
    # the tracker's mask when it refines (the Regressor's cut-out and the outline): the pixels where the Segmenter
    # gives some object more than this probability (None: its likeliest class). A Segmenter that learnt 20 real
    # frames is less sure of views it never saw: on LM-O blocks:4 its likeliest class covers 0.78x the driller's
    # silhouette on test (1.10x on its training frames) and the pose lands 12 cm too far; above 0.2, 0.99x
    # (benchmarks/RESULTS.md, "A Segmenter less sure of views it never saw")
    mask_threshold: Annotated[float, Range(0, 1, open_low=True, open_high=True)] | None = None
    # the tracker: where the Regressor's members agree on the turn (each within this angle of their mean; 0: off),
    # the turn is theirs and refinement gives the position. From a start that good the refiner settles a few
    # degrees off, in the valley the outline leaves about the object's axis (seed-0 pitcher test 5.12 -> 4.2 deg)
    agreed_deg: NonNegative = 0.0
    # the tracker: where the members disagree (one over spin_spread_deg from their mean), the turn is in doubt and
    # the start turned by -spin_deg and +spin_deg about the object's z axis (up, as it stood at its origin pose)
    # is refined too, the best scoring kept (0: off; without members, never). The seed-0 pitcher's new grasp
    # hides its handle and leaves its turn about the axis open (test2 16.31 -> 13.18 deg); on the mug the score
    # picks wrong turns (test2 35.12 -> 36.93), so the pipeline's refine stage keeps it only where it costs val
    # nothing (benchmarks/generalise_cpu.toml sets 45; mfpose.tracker.evaluate.spin_search_on_val)
    spin_deg: NonNegative = 0.0
    spin_spread_deg: NonNegative = 8.0
    # a turned start replaces the refined pose only where it scores this much higher (as retrieval_margin): on the
    # seed-0 pitcher's --split positions val one frame scoring 0.03-0.05 higher at a wrong turn cost the search
    # 0.9 deg, and the refine stage dropped it; 0.05 is the least of 0, 0.01, 0.02, 0.03, 0.05 that costs val
    # nothing there (RESULTS, session 34: its test2 15.58 -> 14.63 deg; the thesis split's 13.17 -> 14.53)
    spin_margin: Fraction = 0.05
    # how the refiner picks among its refined starts: "outline" (the silhouette's IoU, times the colours' agreement
    # with colour_weight; the given pose unless another beats it by retrieval_margin) or "features": the frozen
    # base's features where the model's surface points land, against those of the pick_views posed training views
    # nearest in turn (mfpose.refine.agreement; the model folder's view_features.npz). On LM-O's 20 real training
    # views the outline cannot tell the driller's turns apart and the features can (benchmarks/RESULTS.md,
    # "Which start explains the frame"). The tracker's recrop and spin search still compare by the outline.
    pick: Pick = "outline"
    pick_views: Count = 3
    # with the pick by features, the given pose and the pick_starts other starts whose features agree best before
    # refinement are refined (LM-O: the poses of all 21 refined within one run's noise, in half the time; RESULTS)
    pick_starts: Count = 5
    # with the pick by features: rounds of a search for the turn near each refined start at which the features agree
    # best (search_deg about each camera axis, halved down to 1 deg; ViewAgreement.search), each followed by the
    # outline's refinement again, before the pick (0: off). The features peak within a few degrees of the truth,
    # where the training views' turns are 15 deg apart; they do not pin the depth, so the position stays the
    # outline's (LM-O, RESULTS "The turn searched by the features": the median turn 12.5 -> 11.3 deg alternate,
    # 18.2 -> 10.5 blocks:4, 31.6 -> 25.2 the duck; with 5 starts, twice the refinement's time)
    search_rounds: Natural = 0
    search_deg: Positive = 8.0
    lost_iou: Fraction = 0.4
    # the tracker, given the gripper's pose E with a frame and the robot's hand (a dataset's hand/): after the
    # refinement against the whole mask, the position moves again with the pixels where the hand is in front of
    # the model left out of the outline and the score, so that a mask cut by the fingers does not push the object
    # away; the turn stays (RESULTS, issue 13, "the hand in front": mug test2 4.18 -> 3.36 cm, +2.94 -> +1.32 depth)
    hand: bool = True
    # the Gauss-Newton steps of that second, position-only pass: from where the first left the object it moves by
    # millimetres in its first steps, then back and forth by a third of one (the outline is pixels); six settle
    # even a box moved 3 cm from behind a plate (tests), and the seed-0 pitcher's and mug's splits stay within
    # 0.2 deg and 0.05 cm of twelve at 3 and 6 (RESULTS, session 34)
    hand_iterations: Count = 6

    KIND = "refine"

    def __post_init__(self):
        super().__post_init__()
        if self.search_rounds and self.pick != "features":
            raise ValueError(
                f"refine setting search_rounds = {self.search_rounds}: the search climbs the features' agreement; "
                f'it needs pick = "features" (pick is {self.pick!r})'
            )

    @classmethod
    def for_profile(cls, name: str, **overrides) -> RefineConfig:
        """The named profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` (``None`` ignored)."""
        profiles = {
            "tiny": dict(vertices=3000, points=600, crop=64),
            "cpu": dict(),
            "thesis": dict(vertices=20000, points=3000, crop=128),
        }
        return cls._profile(name, profiles, overrides)
