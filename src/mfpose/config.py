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
