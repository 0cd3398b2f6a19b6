"""Importers of real data into the mfpose dataset format (SPEC §3 "Importers of real data").

- :mod:`.bop` — one object of a BOP scene (``scene_gt.json``, ``scene_camera.json``, ``rgb/``).
- :mod:`.rosbag` — ROS 1 / ROS 2 bags: an image topic plus a pose or TF stream, rounds marked by the user.
- :mod:`.folder` — a plain folder of images with a CSV (or JSON) of poses.
- :mod:`.planned` — images taken at the targets of ``mfpose collect plan`` by your own motion stack, with E per
  image and D per round.

Every importer validates all of its input before it writes anything and raises :class:`ImporterError`
with one sentence naming the file and the problem; it writes the images first and the manifests last
(``dataset.json`` last of all), atomically, so ``mfpose data validate OUT`` passes on what it wrote.
``OUT`` must be a new or empty folder.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mfpose.io import atomic_write

IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
SPLIT_FRACTIONS = (0.75, 0.10, 0.15)


class ImporterError(ValueError):
    """Input that an importer cannot turn into a dataset; the message names the file and the problem."""


def prepare_out(out: str | Path) -> Path:
    """``out`` as a Path, created; raises :class:`ImporterError` when it exists and is not an empty folder."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ImporterError(f"{out} already exists and is not an empty folder; choose a new output folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def random_splits(n: int, rng: np.random.Generator, fractions: Sequence[float] = SPLIT_FRACTIONS) -> list[str]:
    """``n`` split names, a seeded random 75/10/15 % of ``train`` / ``val`` / ``test`` (as the simulator's).

    >>> random_splits(20, np.random.default_rng(0)).count("train")
    15
    """
    order = rng.permutation(n)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    out = [""] * n
    for rank, idx in enumerate(order):
        out[idx] = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
    return out


SEQUENCE_SPLITS = "random, alternate or blocks:K"


def sequence_splits(n: int, how: str, rng: np.random.Generator) -> list[str]:
    """``n`` split names for the frames of a sequence, in its order.

    ``random``: :func:`random_splits`. ``alternate``: even frames ``train``, odd ones ``test``. ``blocks:K``:
    the sequence cut into ``K`` contiguous blocks of (nearly) equal length, even blocks ``train`` and odd
    ones ``test``, so that a test frame's neighbours are test frames too (a real sequence's neighbouring
    frames are near-duplicates, which a random split would spread over train and test). Neither has a
    ``val`` split. A ``ValueError`` says what is wrong with ``how``.

    >>> sequence_splits(6, "alternate", None)
    ['train', 'test', 'train', 'test', 'train', 'test']
    >>> sequence_splits(8, "blocks:4", None)
    ['train', 'train', 'test', 'test', 'train', 'train', 'test', 'test']
    """
    k = check_sequence_split(how)
    if how == "random":
        return random_splits(n, rng)
    if how == "alternate":
        return ["train" if i % 2 == 0 else "test" for i in range(n)]
    if k > n:
        raise ValueError(f"split {how!r}: {k} blocks of {n} frames leave a block empty")
    return ["train" if (i * k // n) % 2 == 0 else "test" for i in range(n)]


def check_sequence_split(how: str) -> int:
    """The number of blocks of a ``blocks:K`` split (0 for ``random`` and ``alternate``); a ``ValueError``
    names anything else."""
    if how in ("random", "alternate"):
        return 0
    k = how.removeprefix("blocks:")
    if not how.startswith("blocks:") or not k.isdigit() or int(k) < 2:
        raise ValueError(f"split {how!r} must be {SEQUENCE_SPLITS} (K >= 2 blocks)")
    return int(k)


def copy_file(src: Path, dst: Path) -> Path:
    """Copy ``src`` to ``dst`` atomically (a copy, not a link: the dataset stays valid if ``src`` goes)."""
    return atomic_write(dst, lambda tmp: shutil.copyfile(src, tmp))


def image_size_of(path: Path) -> tuple[int, int]:
    """``(height, width)`` of an image file from its header; :class:`ImporterError` when missing or unreadable."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise ImporterError(f"{path}: image file is missing")
    try:
        with Image.open(path) as im:
            w, h = im.size
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as e:
        raise ImporterError(f"{path}: image cannot be read ({e})") from None
    return int(h), int(w)


def parse_pose_text(text: str, what: str) -> np.ndarray:
    """A pose ``(7,)`` from ``"x,y,z,qx,qy,qz,qw"`` (metres, xyzw), normalised; :class:`ImporterError` if malformed.

    >>> parse_pose_text("1,2,3,0,0,0,2", "--round-origin")
    array([1., 2., 3., 0., 0., 0., 1.])
    """
    try:
        vals = np.array([float(v) for v in text.split(",")], dtype=np.float64)
    except ValueError:
        vals = np.zeros(0)
    if vals.shape != (7,) or not np.all(np.isfinite(vals)) or np.linalg.norm(vals[3:]) < 1e-9:
        raise ImporterError(f"{what} {text!r} is not a pose x,y,z,qx,qy,qz,qw (7 finite numbers, non-zero quaternion)")
    vals[3:] /= np.linalg.norm(vals[3:])
    return vals


def format_list(items: Sequence, limit: int = 10) -> str:
    """``a, b, c`` — at most ``limit`` items, then ``(and N more)``.

    >>> format_list([1, 2, 3], limit=2)
    '1, 2 (and 1 more)'
    """
    items = [str(i) for i in items]
    text = ", ".join(items[:limit])
    return text + (f" (and {len(items) - limit} more)" if len(items) > limit else "")


__all__ = [
    "ImporterError",
    "IDENTITY_POSE",
    "SPLIT_FRACTIONS",
    "prepare_out",
    "random_splits",
    "copy_file",
    "image_size_of",
    "parse_pose_text",
    "format_list",
]
