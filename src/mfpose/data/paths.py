"""Every path a dataset names, and every per-frame file a run writes, stays inside its folder.

``frames.csv`` names images by relative path, and a stage writes ``RUN/<stage>/<that path>``: an
absolute path, a ``..`` or a symbolic link out would make a read or a write land anywhere. :func:`inside`
is the one place such a path becomes a file: it refuses, with a :class:`DatasetError` naming the
row, anything that resolves outside the folder.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Protocol

from mfpose.data.schema import DatasetError


class NamedFrame(Protocol):
    """What names a frame's files: a :class:`mfpose.data.dataset.Frame`."""

    frame_id: str
    image: str


def path_problem(relative: str) -> str | None:
    """Why ``relative`` cannot name a file inside a folder, as a phrase (``None``: it can).

    >>> path_problem("images/a.jpg") is None, path_problem("../a.jpg"), path_problem("/a.jpg")
    (True, "climbs out with '..'", 'is absolute')
    """
    if not relative.strip():
        return "is empty"
    if any(ord(c) < 32 or ord(c) == 127 for c in relative):
        return "holds a control character"
    if PurePosixPath(relative).is_absolute() or PureWindowsPath(relative).anchor:
        return "is absolute"
    if ".." in PureWindowsPath(relative).parts:  # splits on / and \ alike
        return "climbs out with '..'"
    return None


def inside(
    folder: Path | str, relative: str, where: str, suffix: str | None = None, root: Path | str | None = None
) -> Path:
    """``folder / relative`` (its suffix replaced by ``suffix``, if given), after checking that it
    resolves inside ``root`` (default: ``folder``), symbolic links followed; else a :class:`DatasetError`
    naming ``where``.

    >>> inside("/data", "images/a.jpg", "frames.csv line 2", ".png").as_posix()
    '/data/images/a.png'
    """
    problem = path_problem(relative)
    if problem is None:
        rel = PurePosixPath(relative)
        if suffix is not None:
            rel = rel.with_suffix(suffix) if rel.suffix else rel.with_name(rel.name + suffix)
        path = Path(folder) / rel
        base, real = Path(folder if root is None else root).resolve(), path.resolve()  # symbolic links followed
        if real == base or not real.is_relative_to(base):
            problem = f"resolves to {real}, not to a file inside {folder if root is None else root}"
    if problem is not None:
        raise DatasetError(f"{where}: path {relative!r} {problem}; a dataset names files inside its folder")
    return path


def frame_output(run: Path | str, subfolder: str, frame: NamedFrame, suffix: str | None = None) -> Path:
    """Where a stage writes (and reads back) its file for ``frame``: ``run/subfolder/<the image's
    relative path>`` (``suffix`` replacing its own), never outside ``run`` (a ``subfolder`` linked out too).

    >>> from types import SimpleNamespace
    >>> frame_output("/run", "masks", SimpleNamespace(frame_id="a", image="images/a.jpg"), ".png").as_posix()
    '/run/masks/images/a.png'
    """
    return inside(Path(run) / subfolder, frame.image, f"frame_id {frame.frame_id!r}", suffix, root=run)
