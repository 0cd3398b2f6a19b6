"""Typed configuration, declared in one place and saved beside every output so it can be reproduced."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from mfpose.io import write_json


@dataclass
class CollectConfig:
    """Settings of ``mfpose collect sim`` (SPEC §3, §12).

    ``grid`` is ``"POSITIONSxROTATIONS"``; positions fill a conical grid of 3 depths x 3 x 3 from the
    camera (27) or the first N of it; ``rotation_range_deg`` bounds each Euler angle of the per-target
    rotations around the nominal "presenting" orientation. Noise is the standard deviation of a
    Gaussian on position (mm) and on a rotation vector (deg). ``hz > 0`` records continuously while
    moving at ``joint_speed`` rad/s, instead of one frame per reached target.
    """

    objects: list[str] = field(default_factory=lambda: ["mug", "pitcher", "remote"])
    image_size: tuple[int, int] = (240, 427)
    seed: int = 0
    grid: str = "27x9"
    rotation_range_deg: float = 40.0
    backgrounds: str | None = None
    test2_backgrounds: str | None = None
    noise_d_mm: float = 0.0
    noise_d_deg: float = 0.0
    noise_e_mm: float = 0.0
    noise_e_deg: float = 0.0
    hz: float = 0.0
    joint_speed: float = 1.0
    split_fractions: tuple[float, float, float] = (0.75, 0.10, 0.15)
    jpeg_quality: int = 95

    @property
    def grid_shape(self) -> tuple[int, int]:
        try:
            n_pos, n_rot = (int(v) for v in self.grid.lower().split("x"))
        except ValueError:
            raise ValueError(f"--grid {self.grid!r} must be POSITIONSxROTATIONS, e.g. 27x9") from None
        if not (1 <= n_pos <= 27 and n_rot >= 1):
            raise ValueError(f"--grid {self.grid!r}: positions must be 1..27 and rotations at least 1")
        return n_pos, n_rot

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "CollectConfig":
        names = {f.name for f in fields(cls)}
        cfg = cls(**{k: v for k, v in d.items() if k in names})
        cfg.image_size = tuple(cfg.image_size)  # type: ignore[assignment]
        cfg.split_fractions = tuple(cfg.split_fractions)  # type: ignore[assignment]
        return cfg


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
class LabelerConfig:
    """Settings of the Approximate Labeler (SPEC §4, thesis §3.3, §4.3.1, Algorithm 1).

    Training: a GAP-HiRes head (two biased 3x3 convs with ReLU, a 1x1 conv to the classes, global
    average pooling) on ``backbone`` cut at ``backbone_end``; SGD with Nesterov momentum, ``lr``
    decayed exponentially to ``lr * lr_final_fraction`` over ``iterations``, weight decay, random
    scale / pad-crop / mirror. ``image_size`` is the classifier's input (``None``: the dataset's).

    Algorithm 1 constants (the thesis' values are the defaults): ``cam_threshold`` 0.35,
    ``csm_std_factor`` 4 (threshold = mean + 4 std of |CSM|), ``csm_blur_kernel`` 5,
    ``close_kernel`` 3 x ``close_iterations`` 2, ``bg_threshold`` 0.20, ``min_mask_pixels`` 200.
    ``full_resolution_cams`` runs the classifier on the dataset image scaled by ``cam_scale`` at
    labelling time instead of at ``image_size`` (thesis §5.3.2). ``kinematic_prior`` keeps
    foreground seeds within ``prior_radius_m`` of the object's position projected from the robot's
    pose and makes everything beyond ``prior_bg_factor`` radii background.

    Profiles: ``tiny`` (tests, seconds), ``cpu`` (this 2-core machine), ``thesis`` (the paper).
    """

    profile: str = "cpu"
    setting: str = "sol"  # sol: object vs noclass; mol: every object + noclass
    object: str | None = None
    backbone: str = "efficientnet_lite0"
    backbone_end: str = "stride16"
    pretrained: bool = True
    weights: str | None = None
    freeze_backbone: bool = True
    head_channels: tuple[int, int] = (256, 256)
    image_size: tuple[int, int] | None = None
    train_splits: tuple[str, ...] = ("train",)
    eval_splits: tuple[str, ...] = ("val", "test", "test2")
    label_splits: tuple[str, ...] = ("train", "val", "test")
    iterations: int = 300
    batch_size: int = 16
    lr: float = 1e-2
    lr_final_fraction: float = 0.1
    momentum: float = 0.9
    weight_decay: float = 1e-4
    scale_range: tuple[float, float] = (0.8, 1.2)
    pad_fraction: float = 0.1
    mirror: bool = True
    balanced_classes: bool = True
    seed: int = 0
    checkpoint_every: int = 50
    # Algorithm 1
    cam_class: str = "top"  # "top": the highest scoring class (thesis); "label": the frame's known class
    cam_threshold: float = 0.35
    csm_std_factor: float = 4.0
    csm_blur_kernel: int = 5
    csm_blur_before_threshold: bool = False  # True: the thesis pseudocode's order (blur, then threshold)
    close_kernel: int = 3
    close_iterations: int = 2
    bg_threshold: float = 0.20
    fg_seed_erode: int = 2  # erode the definite-foreground seeds by this many pixels (0: the thesis, no erosion)
    grabcut_iterations: int = 5
    grabcut_margin: int | None = 16  # GrabCut on the box around the non-background seeds + margin (None: all)
    min_mask_pixels: int = 200
    full_resolution_cams: bool = False
    cam_scale: float = 1.0
    kinematic_prior: bool = False
    prior_radius_m: float = 0.12
    prior_bg_factor: float = 2.0

    # fields that define the trained model: a checkpoint must agree on them to be resumed or used
    MODEL_FIELDS = ("setting", "object", "backbone", "backbone_end", "head_channels")

    @classmethod
    def for_profile(cls, name: str, **overrides) -> "LabelerConfig":
        """The named size profile (``tiny``, ``cpu``, ``thesis``) with ``overrides`` applied."""
        profiles = {
            "tiny": dict(head_channels=(32, 32), iterations=30, batch_size=8, lr=2e-2, checkpoint_every=10,
                         min_mask_pixels=8),
            "cpu": dict(),
            "thesis": dict(backbone="vgg16", backbone_end="conv5_3_hires", freeze_backbone=False,
                           head_channels=(1024, 1024), image_size=(240, 427), iterations=4000, batch_size=32,
                           lr=5e-5, checkpoint_every=250),
        }  # fmt: skip
        if name not in profiles:
            raise ValueError(f"unknown labeler profile {name!r}; choose from {', '.join(profiles)}")
        cfg = cls(profile=name, **profiles[name])
        if overrides.get("backbone") and not overrides.get("backbone_end"):  # that backbone's sharp-CAM cut
            overrides["backbone_end"] = {"vgg16": "conv5_3_hires", "efficientnet_lite0": "stride16"}.get(
                overrides["backbone"], cfg.backbone_end)
        names = {f.name for f in fields(cls)}
        for k, v in overrides.items():
            if k not in names:
                raise ValueError(f"LabelerConfig has no setting {k!r}")
            if v is not None:
                setattr(cfg, k, v)
        return cfg

    def model_key(self) -> dict:
        d = self.to_json()
        return {k: d[k] for k in self.MODEL_FIELDS}

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "LabelerConfig":
        names = {f.name for f in fields(cls)}
        cfg = cls(**{k: v for k, v in d.items() if k in names})
        for k in ("head_channels", "scale_range", "train_splits", "eval_splits", "label_splits"):
            setattr(cfg, k, tuple(getattr(cfg, k)))
        if cfg.image_size is not None:
            cfg.image_size = tuple(cfg.image_size)  # type: ignore[assignment]
        return cfg


PROFILES = ("tiny", "cpu", "thesis")


@dataclass
class RegressorConfig:
    """Settings of ``mfpose regress train`` (thesis §4.3.3, SPEC §6); ``for_profile`` fills the sizes.

    ``feature_cache``: with a frozen pretrained base, compute its features once for ``augment_copies``
    colour/spatially augmented copies of every training image and train the siblings on those (the
    ``cpu`` profile; the same augmentations, a finite sample of them). Off: two passes through the
    base every step, as in the thesis. ``split``: ``thesis`` keeps the dataset's random split;
    ``positions`` re-splits the training rounds by whole grid positions, so no test pose sits on a
    training grid position.
    """

    profile: str = "cpu"
    objects: str = "mug"  # one object name, or "all"
    input: str = "raw"  # raw | segmented
    segmented_dir: str | None = None
    loss: str = "mse+quatdif"
    backbone: str = "efficientnet_lite0"
    base_end: str | None = None  # default per backbone: vgg16 pool3, efficientnet_lite0 stride16
    pretrained: bool = True
    weights: str | None = None
    architecture: str = "vggsibs"  # vggsibs | unified
    rotation_head: str = "quat"
    orientation_end: str | None = None  # an earlier base layer for the orientation sibling (e.g. stride8)
    dropout: float = 0.25  # the thesis' keep probability 0.75
    width: int = 128
    split: str = "thesis"  # thesis | positions
    image_scale: float = 1.0
    iterations: int = 1500
    batch_size: int = 32
    lr_position: float = 1e-3
    lr_orientation: float = 5e-4
    feature_cache: bool = True
    augment_copies: int = 4
    orientation_crop: int = 0  # > 0: the orientation sibling sees an object-centred crop of this many pixels
    crop_extent: float = 0.30  # the crop's width in metres at the object's depth
    crop_jitter: float = 0.10  # training: shift/scale of the crop window, as a fraction of it
    checkpoint_every: int = 250
    seed: int = 0
    threads: int = 2

    @classmethod
    def for_profile(cls, profile: str, **overrides) -> "RegressorConfig":
        if profile not in PROFILES:
            raise ValueError(f"unknown profile {profile!r}; choose from {', '.join(PROFILES)}")
        sizes = {
            "tiny": dict(iterations=30, batch_size=8, augment_copies=1, width=16, checkpoint_every=10),
            "cpu": dict(iterations=1500, batch_size=32, augment_copies=4),
            "thesis": dict(iterations=15000, batch_size=32, feature_cache=False, backbone="vgg16", width=256),
        }[profile]
        return cls(profile=profile, **{**sizes, **{k: v for k, v in overrides.items() if v is not None}})

    @property
    def end(self) -> str:
        return self.base_end or {"vgg16": "pool3", "efficientnet_lite0": "stride16"}[self.backbone]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "RegressorConfig":
        return cls(**{k: v for k, v in d.items() if k in {f.name for f in fields(cls)}})
