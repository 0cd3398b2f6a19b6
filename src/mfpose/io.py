"""Atomic file writes: a reader never sees a half-written file, an interruption loses nothing written."""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # not POSIX: locks are no-ops
    fcntl = None


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it onto ``path``
    (with the permissions a plain ``open`` would give it under the current umask).

    >>> import tempfile; d = tempfile.mkdtemp()
    >>> atomic_write(Path(d) / "a.txt", lambda p: p.write_text("hi")).read_text()
    'hi'
    """
    return atomic_writes({Path(path): write})[0]


def atomic_writes(writes: dict[Path, Callable[[Path], None]]) -> list[Path]:
    """:func:`atomic_write` for files that must change together (manifests checked against each other):
    every file is written to its temporary first, then all are renamed in order. A failure while writing
    changes none of them; a kill leaves the old set or the new one but for the microseconds of the renames,
    not the seconds of serialising a large CSV."""
    temps: dict[Path, Path] = {}
    try:
        for path, write in writes.items():
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix)
            os.close(fd)
            temps[path] = Path(tmp)
            write(temps[path])
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would hide results from the user's group
        for path, tmp in temps.items():
            os.replace(tmp, path)
    except BaseException:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        raise
    return list(temps)


# mkstemp's names in atomic_writes: "." + the file's name + "." + 8 random characters + ".tmp" + its suffix
_TEMP_NAME = re.compile(r"\..+\.[a-z0-9_]{8}\.tmp(\.[^.]+)?")


def remove_stale_temps(folder: str | Path) -> list[Path]:
    """Delete the temporaries that :func:`atomic_writes` left in ``folder`` (not below it) when a kill
    stopped it between writing and renaming; the removed paths. Only for the folder's one writer
    (:func:`folder_lock`): another writer's temporaries are live.

    >>> import tempfile; d = Path(tempfile.mkdtemp()); _ = (d / ".frames.csv.ab12cd_9.tmp.csv").write_text("")
    >>> [p.name for p in remove_stale_temps(d)], list(d.iterdir())
    (['.frames.csv.ab12cd_9.tmp.csv'], [])
    """
    stale = [p for p in Path(folder).iterdir() if _TEMP_NAME.fullmatch(p.name) and p.is_file()]
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_json_object(path: str | Path, error: type[Exception] = ValueError, missing: str = "missing") -> dict:
    """The JSON object in ``path``; ``error`` with one sentence naming the file when it is missing
    (``missing`` says what to do), not JSON, or not an object.
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise error(f"{path}: expected a JSON object")
    return doc


def load_torch_file(path: str | Path, error: type[Exception], missing: str, unreadable: str):
    """``torch.load(path, weights_only=True)`` on the CPU; ``error`` with one sentence naming the file
    when it is missing (``missing`` says what to do) or cannot be unpickled (``unreadable``)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (any unpickling failure is the same user problem)
        raise error(f"{path}: {unreadable} ({type(e).__name__}: {e})") from None


CHECKPOINT_KEYS = (
    "format",
    "version",
    "model",
    "optimizer",
    "scheduler",
    "step",
    "config",
    "rng",
    "history",
    "done",
)  # fmt: skip  (the schema every stage's checkpoint.pt follows; "torch_rng" beside them)


def load_stage_checkpoint(
    path: str | Path,
    error: type[Exception],
    stage: str,
    command: str,
    format: str,
    version: int,
    upgrades: dict[str, Callable[[dict], dict]] | None = None,
) -> dict:
    """A stage's checkpoint (:func:`save_stage_checkpoint`), loaded with ``weights_only=True`` on the CPU
    and checked to be ``format`` at ``version``; otherwise ``error`` with one sentence naming the file
    (``stage``: e.g. "Labeler"; ``command``: how to make one). Anything that is not a checkpoint of
    this schema (garbage, another pickle or zip, a dict of other keys) is "not an mfpose checkpoint".
    ``upgrades``: an older layout's ``format`` -> a function giving this schema's dict from it."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: no {stage} checkpoint; run `{command}` first")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001  (torch's own message would suggest weights_only=False: never that)
        state = None
    if isinstance(state, dict) and state.get("format") in (upgrades or {}):
        state = upgrades[state["format"]](state)
    if not isinstance(state, dict) or not set(CHECKPOINT_KEYS) <= set(state):
        if isinstance(state, dict) and str(state.get("format", "")).startswith("mfpose-"):  # before this schema
            raise error(
                f"{path}: a {stage} checkpoint of an older mfpose ({state['format']}); run `{command}` in a new folder"
            )
        raise error(f"not an mfpose checkpoint ({path})")
    if state["format"] != format:
        raise error(f"{path}: not a {stage} checkpoint (it comes from another model)")
    if state["version"] != version:
        raise error(f"{path}: {stage} checkpoint version {state['version']} is not the supported version {version}")
    return state


def save_stage_checkpoint(
    path: str | Path,
    format: str,
    version: int,
    model,
    optimizer,
    scheduler,
    step: int,
    config: dict,
    gen,
    history: list,
    done: bool,
    **extra,
) -> None:
    """Write a trainer's checkpoint atomically, readable by :func:`load_stage_checkpoint`: the model,
    optimiser, scheduler (``None``: constant rates), step, config (JSON), the RNG states (``gen`` and
    torch's global one, which dropout draws from), history (JSON), whether training finished, and
    ``extra`` entries (tensors, strings, lists: what ``torch.load(weights_only=True)`` accepts)."""
    import torch

    state = {
        "format": format,
        "version": version,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "step": int(step),
        "config": json.dumps(config),
        "rng": gen.get_state(),
        "torch_rng": torch.get_rng_state(),
        "history": json.dumps(history),
        "done": bool(done),
        **extra,
    }
    atomic_write(path, lambda p: torch.save(state, p))


def restore_stage_checkpoint(state: dict, model, optimizer, scheduler, gen) -> tuple[int, list, bool]:
    """Load a checkpoint of :func:`save_stage_checkpoint` (as read by :func:`load_stage_checkpoint`) back
    into the trainer's model, optimiser, scheduler, generator and torch's global RNG; returns
    ``(step, history, done)``."""
    import torch

    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    if scheduler is not None:
        scheduler.load_state_dict(state["scheduler"])
    gen.set_state(state["rng"])
    if "torch_rng" in state:  # Labeler checkpoints written before it was saved: the Labeler has no dropout
        torch.set_rng_state(state["torch_rng"])
    return state["step"], state["history"], state["done"]


def read_json_or_empty(path: str | Path) -> dict:
    """The JSON object of a log the program rewrites (``label_log.json``, ...); ``{}`` when it is missing
    or was left unreadable, so that the work it records is redone rather than trusted."""
    try:
        doc = json.loads(Path(path).read_text()) if Path(path).is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return doc if isinstance(doc, dict) else {}


def hash_file(path: str | Path, h):
    """``h`` (a ``hashlib`` object) updated with the bytes of ``path``, read in 1 MiB chunks; returns ``h``."""
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda p: p.write_text(text))


def write_texts(texts: dict[Path, str]) -> list[Path]:
    """Write each ``{path: text}`` atomically, the files together (:func:`atomic_writes`)."""
    return atomic_writes({Path(path): (lambda p, t=text: p.write_text(t)) for path, text in texts.items()})


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return write_text(path, json_text(obj))


def json_text(obj: Any) -> str:
    """``obj`` as the indented JSON :func:`write_json` writes (numpy arrays and paths as lists and strings)."""
    return json.dumps(obj, indent=2, default=_json_default) + "\n"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot write {type(o).__name__} as JSON")


def write_npz(path: str | Path, **arrays) -> Path:
    """Write ``arrays`` to ``path`` as an uncompressed ``.npz`` atomically (an open file: numpy adds no suffix)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    return atomic_write(path, write)


def write_image(path: str | Path, image: np.ndarray, jpeg_quality: int = 95) -> Path:
    """Write an RGB ``(H, W, 3)`` or grey ``(H, W)`` uint8 image atomically; the suffix picks the format."""
    import cv2

    path = Path(path)
    bgr = image[..., ::-1] if image.ndim == 3 else image
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if path.suffix.lower() in (".jpg", ".jpeg") else []

    def write(tmp: Path) -> None:
        ok, buf = cv2.imencode(path.suffix, np.ascontiguousarray(bgr), params)
        if not ok:
            raise OSError(f"could not encode {path}")
        tmp.write_bytes(buf.tobytes())

    return atomic_write(path, write)


LOCK_NAME = ".mfpose.lock"


class FolderInUse(RuntimeError):
    """Another process holds the folder's lock."""


@contextlib.contextmanager
def file_lock(path: str | Path, wait: bool = True):
    """An exclusive ``flock`` on ``path`` for the ``with`` block; yields the open lock file.

    ``wait=False`` raises ``BlockingIOError`` at once when another process holds it. A no-op where
    there is no ``fcntl`` (not POSIX).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        if fcntl is None:
            yield fh
            return
        fcntl.flock(fh, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        try:
            yield fh
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@contextlib.contextmanager
def folder_lock(folder: str | Path):
    """Hold ``folder/.mfpose.lock`` while a command writes ``folder`` (created if need be).

    A second writer gets :class:`FolderInUse` at once, naming the holder's pid and command, instead
    of interleaving its files with the first one's. The lock dies with its process (``kill -9`` too);
    the temporaries a killed writer left are removed when the next one takes the lock.

    >>> import tempfile; d = Path(tempfile.mkdtemp())
    >>> with folder_lock(d):
    ...     with folder_lock(d):  # doctest: +ELLIPSIS
    ...         pass
    Traceback (most recent call last):
    mfpose.io.FolderInUse: ... is being written by another mfpose process (pid ...); wait for it or use another folder
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if "TORCHELASTIC_RUN_ID" in os.environ and int(os.environ.get("RANK", "0")) > 0:
        yield  # the ranks of one torchrun job are one writer: rank 0 holds the lock
        return
    lock = file_lock(folder / LOCK_NAME, wait=False)
    try:
        fh = lock.__enter__()
    except BlockingIOError:
        holder = (folder / LOCK_NAME).read_text().strip() or "pid unknown"
        raise FolderInUse(
            f"{folder} is being written by another mfpose process ({holder}); wait for it or use another folder"
        ) from None
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}: {' '.join([Path(sys.argv[0]).name, *sys.argv[1:]])}")
        fh.flush()
        remove_stale_temps(folder)
        yield
    finally:
        fh.truncate(0)  # a finished writer leaves an empty lock file: a folder's bytes do not depend on its pid
        lock.__exit__(None, None, None)
