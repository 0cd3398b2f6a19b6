"""Import a plain folder of images with a table of poses as an mfpose dataset.

The table is a CSV (or a JSON list of objects) with columns ``image, x, y, z, qx, qy, qz, qw`` and,
optionally, ``round``, ``split`` and ``environment``. Conventions:

- ``image`` is a path relative to the images folder (no ``..``, not absolute); the image is copied to
  ``images/<that path>`` and the frame id is the path without its suffix.
- ``x..qw`` is the object's **label** pose (metres, xyzw quaternion): its pose relative to whatever
  reference the user chose (its origin pose, or the camera). A quaternion further than 1e-3 from unit
  norm is an error; nearer ones are normalised. With no robot, ``ee_*`` (E) repeats the label and every
  round's D is the identity. ``dataset.json`` has no camera model and no origin pose (unknown).
- ``round`` (integer, default 1) groups frames; ``split`` is one of train / val / test / test2 / test2_bg,
  rows without it get a seeded 75/10/15 % train/val/test split per round. ``environment`` defaults to
  ``default`` for training splits and to the split's name for test2 / test2_bg rows.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path, PurePosixPath

import numpy as np

from mfpose.data.dataset import Frame, Round, new_info, write_frames_csv
from mfpose.data.importers import IDENTITY_POSE, ImporterError, copy_file, image_size_of, prepare_out, random_splits
from mfpose.data.schema import NEW_ENVIRONMENT_SPLITS, NOCLASS, SPLITS, TRAINING_SPLITS
from mfpose.io import write_json

POSE_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw")
REQUIRED = ("image", *POSE_KEYS)


def read_pose_table(path: str | Path, required: tuple[str, ...] = REQUIRED) -> list[dict[str, str]]:
    """Rows of a CSV (or ``.json`` list of objects) as dicts of strings, with the ``required`` columns;
    :class:`ImporterError` if unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ImporterError(f"{path}: pose table is missing")
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ImporterError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(doc, list) or not all(isinstance(r, dict) for r in doc):
            raise ImporterError(f"{path}: expected a JSON list of objects with keys {', '.join(required)}")
        rows = [{k: "" if v is None else str(v) for k, v in r.items()} for r in doc]
        header = sorted({k for r in rows for k in r})
    else:
        try:
            with path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                header = [h.strip() for h in (reader.fieldnames or [])]
                rows = [{(k or "").strip(): (v or "").strip() for k, v in r.items()} for r in reader]
        except (UnicodeDecodeError, csv.Error) as e:
            raise ImporterError(f"{path}: not a readable CSV ({e})") from None
    missing = [c for c in required if c not in header]
    if missing:
        raise ImporterError(
            f"{path}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(needs {', '.join(required)})"
        )
    if not rows:
        raise ImporterError(f"{path}: no rows")
    return rows


def import_folder(
    images: str | Path, poses: str | Path, out: str | Path, object_name: str = "object", seed: int = 0
) -> dict:
    """Import the images under ``images`` listed with their poses in ``poses`` into the new dataset ``out``.

    Returns a summary (``object``, ``frames``, ``splits``, ``rounds``). Every row is checked before anything
    is written; the first problem raises :class:`ImporterError` naming the file, line and column.
    """
    images, poses = Path(images), Path(poses)
    if not images.is_dir():
        raise ImporterError(f"{images}: no such images folder")
    if not object_name or object_name == NOCLASS or "/" in object_name:
        raise ImporterError(f"--object {object_name!r} is not a usable object name")
    rows = read_pose_table(poses)
    entries, seen = [], {}
    is_json = poses.suffix.lower() == ".json"
    for i, row in enumerate(rows):
        where = f"{poses} entry {i}" if is_json else f"{poses} line {i + 2}"
        rel = row.get("image", "")
        p = PurePosixPath(rel.replace("\\", "/"))
        if not rel or p.is_absolute() or ".." in p.parts:
            raise ImporterError(f"{where}: image {rel!r} must be a path relative to {images} (no '..')")
        if str(p) in seen:
            raise ImporterError(f"{where}: image {rel!r} is listed twice (also at {seen[str(p)]})")
        seen[str(p)] = where
        vals = []
        for c in POSE_KEYS:
            try:
                v = float(row.get(c, ""))
            except ValueError:
                raise ImporterError(f"{where}: column {c} is {row.get(c)!r}, not a number") from None
            if not math.isfinite(v):
                raise ImporterError(f"{where}: column {c} is {row.get(c)}")
            vals.append(v)
        pose = np.array(vals)
        norm = float(np.linalg.norm(pose[3:]))
        if abs(norm - 1.0) > 1e-3:
            raise ImporterError(f"{where}: quaternion qx,qy,qz,qw has norm {norm:.4f}, not 1 (xyzw order, unit)")
        pose[3:] /= norm
        try:
            rnd = int(row.get("round") or 1)
        except ValueError:
            raise ImporterError(f"{where}: column round is {row.get('round')!r}, not an integer") from None
        split = row.get("split") or ""
        if split and split not in SPLITS:
            raise ImporterError(f"{where}: split {split!r} is not one of {', '.join(SPLITS)}")
        env = row.get("environment") or ("default" if split in ("", *TRAINING_SPLITS) else split)
        entries.append({"where": where, "path": p, "pose": pose, "round": rnd, "split": split, "env": env})

    size0, first = None, None
    for e in entries:
        size = image_size_of(images / e["path"])
        if size0 is None:
            size0, first = size, e["path"]
        elif size != size0:
            raise ImporterError(
                f"{images / e['path']}: image is {size[0]}x{size[1]} but {images / first} is "
                f"{size0[0]}x{size0[1]}; every image must be one size"
            )

    rng = np.random.default_rng(seed)
    by_round: dict[int, list[dict]] = {}
    for e in entries:
        by_round.setdefault(e["round"], []).append(e)
    for rnd, es in sorted(by_round.items()):
        kinds = {"train" if (e["split"] or "train") in TRAINING_SPLITS else e["split"] for e in es}
        if len(kinds) > 1:
            raise ImporterError(
                f"{poses}: round {rnd} mixes training splits with {sorted(kinds - {'train'})}; "
                "give test2 / test2_bg frames their own round"
            )
        todo = [e for e in es if not e["split"]]
        for e, s in zip(todo, random_splits(len(todo), rng)):
            e["split"] = s
    train_envs = {e["env"] for e in entries if e["split"] in TRAINING_SPLITS}
    for split in NEW_ENVIRONMENT_SPLITS:
        shared = train_envs & {e["env"] for e in entries if e["split"] == split}
        if shared:
            raise ImporterError(f"{poses}: environment {sorted(shared)} is in training splits and in {split}")

    out = prepare_out(out)
    frames, rounds = [], []
    for rnd, es in sorted(by_round.items()):
        envs = sorted({e["env"] for e in es})
        rounds.append(
            Round(
                object=object_name,
                round=rnd,
                environment=envs[0] if len(envs) == 1 else ",".join(envs),
                grasp="",
                D=IDENTITY_POSE.tolist(),
                targets=len(es),
                reached=len(es),
            )
        )
    for e in entries:
        rel = "images/" + str(e["path"])
        copy_file(images / e["path"], out / rel)
        frames.append(
            Frame(
                frame_id=str(e["path"].with_suffix("")),
                image=rel,
                object=object_name,
                class_id=1,
                round=e["round"],
                environment=e["env"],
                split=e["split"],
                ee_pose=e["pose"],
                pose=e["pose"],
            )
        )
    info = new_info(
        [NOCLASS, object_name],
        size0,
        None,
        None,
        {object_name: None},
        source="folder",
        folder={"images": str(images), "poses": str(poses), "seed": seed},
        ee_convention="no robot: ee_* repeat the label and D is the identity",
    )
    write_json(out / "rounds.json", {"rounds": [r.to_json() for r in rounds]})
    write_frames_csv(out / "frames.csv", frames)
    write_json(out / "dataset.json", info)
    return {
        "object": object_name,
        "frames": len(frames),
        "rounds": len(rounds),
        "splits": {s: sum(f.split == s for f in frames) for s in SPLITS},
    }


__all__ = ["import_folder", "read_pose_table"]
