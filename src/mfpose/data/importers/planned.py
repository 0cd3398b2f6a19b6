"""Import a collection made with your own motion stack from ``mfpose collect plan``'s plan.

Input: the plan folder (its ``plan.json``, with each round's ``D`` filled in: the end effector's pose
with the gripper closed on the object at O, robot frame, ``x,y,z,qx,qy,qz,qw``), a folder of images and
a table (CSV or JSON list) with one row per image: ``image, object, round, ee_x, ee_y, ee_z, ee_qx,
ee_qy, ee_qz, ee_qw`` (the end effector's reached pose E when the image was taken) and optionally
``position_index, rotation_index, t``. ``object`` is ``noclass`` for the empty-gripper rounds.

Labels are computed as the driver of ``mfpose collect robot`` computes them,
``relative_object_pose(E, D, O)``; each round's split and setting come from the plan (train/val/test
split 75/10/15 %, seeded, for training rounds). ``dataset.json`` takes the plan's camera model and
origin poses, so overlays, the object model and refinement work as on a collected dataset.
"""

from __future__ import annotations

import math
from pathlib import Path, PurePosixPath

import numpy as np

from mfpose.data.dataset import NOCLASS, Frame, Round, new_info, write_frames_csv
from mfpose.data.importers import ImporterError, copy_file, image_size_of, prepare_out, random_splits
from mfpose.data.importers.folder import read_pose_table
from mfpose.geometry import relative_object_pose
from mfpose.io import read_json_object, write_json

EE_KEYS = ("ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw")
REQUIRED = ("image", "object", "round", *EE_KEYS)


def _pose(values, where: str) -> np.ndarray:
    try:
        pose = np.array([float(v) for v in values], float)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ImporterError(f"{where}: {values!r} is not a pose x,y,z,qx,qy,qz,qw (7 finite numbers)")
    norm = float(np.linalg.norm(pose[3:]))
    if abs(norm - 1.0) > 1e-3:
        raise ImporterError(f"{where}: quaternion has norm {norm:.4f}, not 1 (xyzw order, unit)")
    pose[3:] /= norm
    return pose


def read_plan(plan_dir: Path) -> dict:
    """``plan.json`` with every object round's ``D`` filled in, checked; an :class:`ImporterError` names what is not."""
    path = Path(plan_dir) / "plan.json"
    doc = read_json_object(path, ImporterError, missing="missing: write it with mfpose collect plan")
    for key in ("rounds", "origin_poses", "camera"):
        if key not in doc:
            raise ImporterError(f"{path}: no {key!r}; is it a plan written by mfpose collect plan?")
    for r in doc["rounds"]:
        if r["object"] != NOCLASS and r.get("D") is None:
            raise ImporterError(
                f"{path}: round {r['round']} of the {r['object']} has no D; fill in the end effector's pose "
                "with the gripper closed on the object at O"
            )
    return doc


def import_planned(plan_dir: str | Path, images: str | Path, table: str | Path, out: str | Path, seed: int = 0) -> dict:
    """Import ``images`` listed in ``table`` (E per image) with the plan in ``plan_dir`` (D per round) into ``out``."""
    plan_dir, images, table = Path(plan_dir), Path(images), Path(table)
    plan = read_plan(plan_dir)
    if not images.is_dir():
        raise ImporterError(f"{images}: no such images folder")
    rounds = {(r["object"], int(r["round"])): r for r in plan["rounds"]}
    origins = {o: _pose(p, f"{plan_dir / 'plan.json'}: origin of the {o}") for o, p in plan["origin_poses"].items()}
    D = {
        k: None if r.get("D") is None else _pose(r["D"], f"{plan_dir / 'plan.json'}: D of {k}")
        for k, r in rounds.items()
    }
    rows = read_pose_table(table, required=REQUIRED)
    entries, seen = [], {}
    for i, row in enumerate(rows):
        where = f"{table} line {i + 2}"
        rel = PurePosixPath(row["image"].replace("\\", "/"))
        if not row["image"] or rel.is_absolute() or ".." in rel.parts:
            raise ImporterError(f"{where}: image {row['image']!r} must be a path relative to {images} (no '..')")
        if str(rel) in seen:
            raise ImporterError(f"{where}: image {row['image']!r} is listed twice (also at {seen[str(rel)]})")
        seen[str(rel)] = where
        try:
            key = (row["object"], int(row["round"]))
        except ValueError:
            raise ImporterError(f"{where}: round {row['round']!r} is not an integer") from None
        if key not in rounds:
            raise ImporterError(f"{where}: round {key[1]} of the {key[0]} is not in the plan")
        extra = {}
        for c in ("position_index", "rotation_index", "t"):
            try:
                extra[c] = float(row[c]) if row.get(c) not in (None, "") else (0.0 if c == "t" else -1)
            except ValueError:
                raise ImporterError(f"{where}: column {c} is {row[c]!r}, not a number") from None
            if not math.isfinite(extra[c]):
                raise ImporterError(f"{where}: column {c} is {row[c]}")
        entries.append({"where": where, "path": rel, "key": key, "E": _pose([row[c] for c in EE_KEYS], where), **extra})
    size0 = None
    for e in entries:
        size = image_size_of(images / e["path"])
        if size0 is not None and size != size0:
            raise ImporterError(f"{images / e['path']}: image is {size[0]}x{size[1]}, the others {size0[0]}x{size0[1]}")
        size0 = size

    objects = sorted({o for o, _ in rounds} - {NOCLASS})
    classes = [NOCLASS, *objects]
    rng = np.random.default_rng(seed)
    frames, out_rounds = [], []
    out = prepare_out(out)
    for key, r in rounds.items():
        es = [e for e in entries if e["key"] == key]
        if not es:
            continue
        fixed = r["split"] if r["split"] in ("test2", "test2_bg") else None
        splits = [fixed] * len(es) if fixed else random_splits(len(es), rng)
        obj = key[0]
        for n, (e, split) in enumerate(zip(es, splits)):
            rel = "images/" + str(e["path"])
            copy_file(images / e["path"], out / rel)
            pose = None if obj == NOCLASS else relative_object_pose(e["E"], D[key], origins[obj])
            frames.append(
                Frame(
                    frame_id=f"{obj}-r{key[1]}-{n:05d}",
                    image=rel,
                    object=obj,
                    class_id=classes.index(obj),
                    round=key[1],
                    environment=r["environment"],
                    split=split,
                    ee_pose=e["E"],
                    pose=pose,
                    position_index=int(e["position_index"]),
                    rotation_index=int(e["rotation_index"]),
                    t=e["t"],
                )
            )
        out_rounds.append(
            Round(
                object=obj,
                round=key[1],
                environment=r["environment"],
                grasp=r.get("grasp") or "",
                D=None if D[key] is None else D[key].tolist(),
                targets=int(plan.get("targets_per_round", len(es))),
                reached=len(es),
                frames=len(es),
            )
        )
    camera = plan["camera"]
    info = new_info(
        classes,
        size0,
        camera.get("K"),
        camera.get("camera_to_robot"),
        {o: origins.get(o) for o in objects},
        source="plan",
        plan={"plan": str(plan_dir), "images": str(images), "table": str(table), "seed": seed},
    )
    write_json(out / "rounds.json", {"rounds": [r.to_json() for r in out_rounds]})
    write_frames_csv(out / "frames.csv", frames)
    write_json(out / "dataset.json", info)
    return {
        "object": ", ".join(objects),
        "frames": len(frames),
        "rounds": len(out_rounds),
        "splits": {s: sum(f.split == s for f in frames) for s in ("train", "val", "test", "test2", "test2_bg")},
    }


__all__ = ["import_planned", "read_plan"]
