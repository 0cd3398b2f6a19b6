"""The 12-panel figure of the thesis' Appendix A for one image (SPEC §4).

Rows, left to right::

    original image        final mask            masked image
    raw CAM               thresholded CAM       CAM-masked image
    CSM*                  foreground model      foreground image
    largest-component fg  background model      background image
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.io import atomic_write
from mfpose.labeler.approximate_mask import ApproxMask

PANELS = (
    "original",
    "final mask",
    "masked image",
    "raw CAM",
    "thresholded CAM",
    "CAM image",
    "CSM*",
    "foreground model",
    "foreground image",
    "largest fg component",
    "background model",
    "background image",
)


def _masked(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return (image * mask[..., None].astype(image.dtype)).astype(np.uint8)


def panels(image: np.ndarray, r: ApproxMask) -> list[tuple[str, np.ndarray, str | None]]:
    """The 12 ``(title, picture, colormap)`` panels in the thesis' order."""
    return [
        ("original", image, None),
        (f"final mask ({r.source})", r.mask.astype(np.float32), "gray"),
        ("masked image", _masked(image, r.mask), None),
        ("raw CAM", r.cam_raw, "jet"),
        ("thresholded CAM", r.cam_thresh, "jet"),
        ("CAM image", _masked(image, r.cam_thresh > 0), None),
        ("CSM*", r.csm, "gray"),
        ("foreground model", r.foreground, "gray"),
        ("foreground image", _masked(image, r.foreground_mask), None),
        ("largest fg component", _masked(image, r.foreground_largest_cc), None),
        ("background model", r.background.astype(np.float32), "gray"),
        ("background image", _masked(image, r.background), None),
    ]


def labeler_figure(image: np.ndarray, r: ApproxMask, title: str | None = None):
    """A matplotlib ``Figure`` with the 12 panels (4 rows x 3)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    h, w = image.shape[:2]
    fig = Figure(figsize=(3 * 3.2, 4 * 3.2 * h / w + 0.6), dpi=110)
    axes = fig.subplots(4, 3)
    for ax, (name, pic, cmap) in zip(axes.ravel(), panels(image, r)):
        if cmap is None:
            ax.imshow(pic)
        else:
            raw = name == "raw CAM"  # shown on its own scale; every other map is in [0, 1]
            ax.imshow(pic, cmap=cmap, vmin=None if raw else 0.0, vmax=None if raw else 1.0)
        ax.set_title(name, fontsize=8)
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def write_figure(path: Path | str, image: np.ndarray, r: ApproxMask, title: str | None = None) -> Path:
    """Write the figure atomically; the suffix (``.png``, ``.pdf``, ``.jpg``) picks the format."""
    fig = labeler_figure(image, r, title)
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    return atomic_write(path, lambda p: fig.savefig(p, format=fmt))
