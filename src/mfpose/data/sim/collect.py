"""``mfpose collect sim``: the thesis' collection protocol (§4.1, SPEC §3) on a simulated Panda.

Per object: rounds 1-2 in the "wall" environment with two grasps (split 75/10/15 into train / val /
test), round 3 in the "room" with a third grasp (``test2``), round 4 in the room with round 1's grasp
(``test2_bg``: background shift alone). One noclass round (empty gripper) per environment; the room's
is ``test2``. Each round: the object sits at its origin pose O, the robot grasps it and records its
end-effector pose D, then visits the conical grid of targets; unreachable targets are skipped and
counted. Labels are computed from the recorded E and D only; the simulator's true object poses go
to ``truth.csv`` for evaluation.

A round is the unit of work and of resumption: a finished round is saved under ``.rounds/`` and the
dataset manifests are rewritten (atomically) after every round, so a killed collection leaves a valid
dataset of its finished rounds and a rerun does only the rest. Every round draws its randomness from
``(seed, object, round)`` alone, so the result does not depend on order, workers or interruptions.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing as mp
import os
import signal
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.config import CollectConfig, save_config
from mfpose.data.dataset import NOCLASS, Dataset, Frame, Round, new_info, write_frames_csv
from mfpose.data.ground_truth import gt_mask_path, write_truth
from mfpose.data.paths import frame_output
from mfpose.data.schema import SPLITS
from mfpose.geometry import pose_compose, pose_inverse, relative_object_pose
from mfpose.io import LOCK_NAME, write_image, write_json

FINGER_OPENING = {"mug": 0.04, "pitcher": 0.04, "remote": 0.03, NOCLASS: 0.04}
DWELL_S = 0.4  # continuous mode: pause at each target


class CollectionError(RuntimeError):
    """A collection that cannot go on; the message says why in one sentence."""


@dataclass(frozen=True)
class RoundPlan:
    object: str
    round: int
    environment: str
    grasp: str | None  # None for noclass
    split: str | None  # None: split 75/10/15 into train/val/test

    @property
    def key(self) -> str:
        return f"{self.object}-r{self.round}"


def plan_rounds(objects: list[str]) -> list[RoundPlan]:
    """The rounds of a collection, in the order they are written."""
    from mfpose.data.sim.scene import GRASPS

    plans = []
    for obj in objects:
        g = list(GRASPS[obj])
        plans += [
            RoundPlan(obj, 1, "wall", g[0], None),
            RoundPlan(obj, 2, "wall", g[1], None),
            RoundPlan(obj, 3, "room", g[2], "test2"),
            RoundPlan(obj, 4, "room", g[0], "test2_bg"),
        ]
    return plans + [RoundPlan(NOCLASS, 1, "wall", None, None), RoundPlan(NOCLASS, 2, "room", None, "test2")]


def _rng(seed: int, *names: object) -> np.random.Generator:
    return np.random.default_rng([seed, *(zlib.crc32(str(n).encode()) for n in names)])


def conical_grid(camera, n_positions: int) -> np.ndarray:
    """``(n, 3)`` end-effector positions: 3 depths x 3 x 3 directions in a cone around the camera axis.

    The spread grows with depth, like the camera's frustum, so every target stays in view.
    """
    eye = np.asarray(camera.position, float)
    axis = np.asarray(camera.target, float) - eye
    axis /= np.linalg.norm(axis)
    right = np.cross(axis, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, axis)
    points = []
    for depth in (0.62, 0.74, 0.86):
        for v in (-1, 0, 1):
            for h in (-1, 0, 1):
                d = axis + np.tan(np.radians(13)) * h * right + np.tan(np.radians(7)) * v * up
                points.append(eye + depth * d / np.linalg.norm(d))
    return np.array(points[:n_positions])


def grid_targets(cfg: CollectConfig, camera) -> np.ndarray:
    """``(positions, rotations, 7)`` end-effector targets; each position gets its own seeded rotations."""
    from mfpose.data.sim.scene import NOMINAL_EE

    n_pos, n_rot = cfg.grid_shape
    positions = conical_grid(camera, n_pos)
    rng = _rng(cfg.seed, "grid")
    targets = np.zeros((n_pos, n_rot, 7))
    for k in range(n_pos):
        euler = rng.uniform(-cfg.rotation_range_deg, cfg.rotation_range_deg, size=(n_rot, 3))
        euler[0] = 0.0  # the first rotation of every position is the nominal one
        rot = NOMINAL_EE * Rotation.from_euler("xyz", euler, degrees=True)
        targets[k, :, :3] = positions[k]
        targets[k, :, 3:] = rot.as_quat()
    return targets


def _noise_pose(rng: np.random.Generator, mm: float, deg: float) -> np.ndarray:
    pos = rng.normal(scale=mm / 1000.0, size=3) if mm > 0 else np.zeros(3)
    rotvec = rng.normal(scale=np.radians(deg), size=3) if deg > 0 else np.zeros(3)
    return np.concatenate([pos, Rotation.from_rotvec(rotvec).as_quat()])


def _photos(cfg: CollectConfig, env: str) -> list[Path]:
    from mfpose.data.sim.scene import DEFAULT_BACKGROUNDS, list_photos

    chosen = cfg.backgrounds if env == "wall" else cfg.test2_backgrounds
    return list_photos(Path(chosen) if chosen else DEFAULT_BACKGROUNDS[env])


def _trajectory(configs: list[np.ndarray], labels: list[tuple[int, int]], hz: float, speed: float):
    """Continuous mode: joint configurations sampled at ``hz`` while moving between reached targets.

    Yields ``(t, joints, (position_index, rotation_index))``; the indices are -1 between targets.
    """
    segments, t0 = [], 0.0
    for i, q in enumerate(configs):
        if i > 0:
            dur = float(np.max(np.abs(q - configs[i - 1]))) / speed
            segments.append((t0, t0 + dur, configs[i - 1], q, (-1, -1)))
            t0 += dur
        segments.append((t0, t0 + DWELL_S, q, q, labels[i]))
        t0 += DWELL_S
    t, dt = 0.0, 1.0 / hz
    for start, end, qa, qb, label in segments:
        while t < end:
            a = 0.0 if end == start else (t - start) / (end - start)
            yield t, (1 - a) * qa + a * qb, label
            t += dt


def collect_round(cfg: CollectConfig, plan: RoundPlan, out: Path, tick: Callable[[int], None]) -> dict:
    """Collect one round into ``out``; returns its frames, truth rows and round record."""
    from mfpose.data.sim.scene import ORIGIN_POSE, World, default_camera, grasp_object_in_gripper

    camera = default_camera(*cfg.image_size)
    targets = grid_targets(cfg, camera)
    rng = _rng(cfg.seed, plan.object, plan.round)
    has_object = plan.object != NOCLASS
    world = World(
        camera,
        plan.environment,
        _photos(cfg, plan.environment),
        cfg.seed * 1000 + (plan.environment == "room"),
        plan.object if has_object else None,
    )
    try:
        O = ORIGIN_POSE
        D = grasp = None
        if has_object:
            # A person puts the object at O (within noise); the robot grasps it and records D.
            placed = pose_compose(O, _noise_pose(rng, cfg.noise_d_mm, cfg.noise_d_deg))
            want = pose_compose(placed, pose_inverse(grasp_object_in_gripper(plan.object, plan.grasp)))
            if world.solve_ik(want) is None:
                raise CollectionError(
                    f"the robot cannot reach grasp {plan.grasp!r} of the {plan.object} at its origin pose"
                )
            D = world.ee_pose()
            grasp = pose_compose(pose_inverse(D), placed)  # the object in the hand, fixed for the round

        reached, labels, failures = [], [], 0
        for k in range(targets.shape[0]):
            for j in range(targets.shape[1]):
                q = world.solve_ik(targets[k, j])
                if q is None:
                    failures += 1
                else:
                    reached.append(q)
                    labels.append((k, j))
                if cfg.hz <= 0:
                    tick(1)
        if cfg.hz > 0:
            samples = list(_trajectory(reached, labels, cfg.hz, cfg.joint_speed))
        else:
            samples = [(float(i), q, lab) for i, (q, lab) in enumerate(zip(reached, labels))]

        frames, truth = [], []
        for i, (t, q, (k, j)) in enumerate(samples):
            world.set_joints(q, FINGER_OPENING[plan.object])
            E_true = world.ee_pose()
            world.place_object(pose_compose(E_true, grasp) if has_object else None)
            rgb, mask = world.render()
            E = pose_compose(E_true, _noise_pose(rng, cfg.noise_e_mm, cfg.noise_e_deg))
            frame = Frame(
                frame_id=f"{plan.key}-{i:05d}",
                image=f"images/{plan.object}/r{plan.round}/{i:05d}.jpg",
                object=plan.object,
                class_id=0,
                round=plan.round,
                environment=plan.environment,
                split="",
                ee_pose=E,
                pose=relative_object_pose(E, D, O) if has_object else None,
                position_index=k,
                rotation_index=j,
                t=t,
            )
            write_image(frame_output(out, ".", frame), rgb, cfg.jpeg_quality)
            write_image(gt_mask_path(out, frame), mask.astype(np.uint8) * 255)
            frames.append(frame)
            if has_object:
                truth.append((frame.frame_id, pose_compose(pose_inverse(O), world.object_pose())))
            tick(0)  # progress in continuous mode; every frame, a worker's chance to see its parent gone
    finally:
        world.close()

    _assign_splits(frames, plan, cfg.split_fractions, rng)
    return {
        "frames": [f.row() for f in frames],
        "truth": [(fid, pose.tolist()) for fid, pose in truth],
        "round": Round(
            object=plan.object,
            round=plan.round,
            environment=plan.environment,
            grasp=plan.grasp or "",
            D=None if D is None else D.tolist(),
            targets=int(targets.shape[0] * targets.shape[1]),
            reached=len(reached),
            ik_failures=failures,
            frames=len(frames),
            extra={"split": plan.split or "train/val/test", "grasp_in_hand": None if grasp is None else grasp.tolist()},
        ).to_json(),
    }


def _assign_splits(frames: list[Frame], plan: RoundPlan, fractions, rng: np.random.Generator) -> None:
    if plan.split is not None:
        for f in frames:
            f.split = plan.split
        return
    order = rng.permutation(len(frames))
    n_train = int(round(fractions[0] * len(frames)))
    n_val = int(round(fractions[1] * len(frames)))
    for rank, idx in enumerate(order):
        frames[idx].split = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"


# ----------------------------------------------------------------------------- orchestration

_progress_queue = None
_parent_pid = None
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _init_worker(queue, parent_pid: int) -> None:
    """A collection worker dies with its parent: a ``kill -9`` of ``collect sim`` gives the pool no
    chance to stop it, and it would go on writing images into the folder."""
    global _progress_queue, _parent_pid
    _progress_queue, _parent_pid = queue, parent_pid
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            pass  # the check in _tick still stops it
    _tick(0)  # the parent may have died before prctl


def _tick(n: int) -> None:
    """Report ``n`` targets done; exit at once if the parent is gone (elsewhere than on Linux, the only check)."""
    if os.getppid() != _parent_pid:
        os._exit(1)
    if n and _progress_queue is not None:
        _progress_queue.put(n)


def _run_unit(args: tuple[CollectConfig, RoundPlan, str]) -> str:
    cfg, plan, out = args
    result = collect_round(cfg, plan, Path(out), _tick)
    write_json(Path(out) / ".rounds" / f"{plan.key}.json", result)
    return plan.key


def _frames_from_rows(rows: list[dict], classes: list[str]) -> list[Frame]:
    from mfpose.data.dataset import EE_COLUMNS, POSE_COLUMNS

    frames = []
    for r in rows:
        pose = None if r["x"] == "" else np.array([float(r[c]) for c in POSE_COLUMNS])
        frames.append(
            Frame(
                frame_id=r["frame_id"],
                image=r["image"],
                object=r["object"],
                class_id=classes.index(r["object"]),
                round=int(r["round"]),
                environment=r["environment"],
                split=r["split"],
                ee_pose=np.array([float(r[c]) for c in EE_COLUMNS]),
                pose=pose,
                position_index=int(r["position_index"]),
                rotation_index=int(r["rotation_index"]),
                t=float(r["t"]),
            )
        )
    return frames


def write_manifests(cfg: CollectConfig, out: Path, plans: list[RoundPlan]) -> Dataset:
    """Rewrite ``dataset.json``, ``rounds.json``, ``frames.csv`` and ``truth.csv`` from the finished rounds."""
    from mfpose.data.sim.scene import ORIGIN_POSE, default_camera

    classes = [NOCLASS, *cfg.objects]
    frames, rounds, truth = [], [], []
    for plan in plans:
        unit = out / ".rounds" / f"{plan.key}.json"
        if not unit.is_file():
            continue
        doc = json.loads(unit.read_text())
        frames += _frames_from_rows(doc["frames"], classes)
        rounds.append(Round.from_json(doc["round"]))
        truth += [(fid, np.array(pose)) for fid, pose in doc["truth"]]
    camera = default_camera(*cfg.image_size)
    info = new_info(
        classes,
        cfg.image_size,
        camera.K,
        camera.camera_to_robot,
        {o: ORIGIN_POSE for o in cfg.objects},
        source="sim",
        complete=len(rounds) == len(plans),
        collect_config=cfg.to_json(),
    )
    ds = Dataset(root=out, info=info, frames=frames, rounds=rounds)
    write_truth(out / "truth.csv", truth)
    write_json(out / "rounds.json", {"rounds": [r.to_json() for r in rounds]})
    write_frames_csv(out / "frames.csv", frames)
    write_json(out / "dataset.json", info)  # last: its "complete" flag says the rest is written
    return ds


def collect_sim(cfg: CollectConfig, out: Path, workers: int | None = None, show_progress: bool = True) -> Dataset:
    """Run (or resume) a simulated collection into ``out`` and return the dataset."""
    from mfpose.data.sim.scene import GRASPS

    out = Path(out)
    unknown = [o for o in cfg.objects if o not in GRASPS]
    if unknown:
        raise CollectionError(f"unknown object {unknown[0]!r}; the simulator has {', '.join(GRASPS)}")
    cfg.grid_shape  # noqa: B018  (validates --grid)
    for env in ("wall", "room"):
        _photos(cfg, env)  # fail now, not in a worker, on a bad background folder
    cfg_path = out / "collect_config.json"
    if cfg_path.is_file():
        old = json.loads(cfg_path.read_text())
        if old != json.loads(json.dumps(cfg.to_json())):
            diff = sorted(
                k for k in set(old) | set(cfg.to_json()) if old.get(k) != json.loads(json.dumps(cfg.to_json())).get(k)
            )
            raise CollectionError(
                f"{out} holds a collection made with other settings ({', '.join(diff)}); use a new folder or the "
                "same settings"
            )
    elif out.exists() and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise CollectionError(f"{out} is not empty and holds no collection to resume; choose a new folder")
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg_path, cfg)

    plans = plan_rounds(cfg.objects)
    todo = [p for p in plans if not (out / ".rounds" / f"{p.key}.json").is_file()]
    n_pos, n_rot = cfg.grid_shape
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    if todo:
        _run_all(cfg, out, plans, todo, workers, n_pos * n_rot, show_progress)
    return write_manifests(cfg, out, plans)


def _run_all(cfg, out, plans, todo, workers, per_round, show_progress) -> None:
    from mfpose.training import StageProgress

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    with StageProgress(show_progress) as prog:
        prog.stage("collecting targets", len(todo) * per_round)
        with ctx.Pool(workers, initializer=_init_worker, initargs=(queue, os.getpid())) as pool:
            pending = pool.imap_unordered(_run_unit, [(cfg, p, str(out)) for p in todo])
            done = 0
            while done < len(todo):
                try:
                    pending.next(timeout=0.2)
                    done += 1
                    write_manifests(cfg, out, plans)
                except mp.TimeoutError:
                    pass
                while not queue.empty():
                    prog.advance(queue.get())


def collection_summary(ds: Dataset) -> list[dict]:
    """Per object and split: frame count and the mean-pose baseline's errors (training mean pose)."""
    from mfpose.evaluation.metrics import mean_pose_baseline

    rows = []
    for obj in ds.classes:
        train = ds.select("train", [obj])
        for split in SPLITS:
            frames = ds.select(split, [obj])
            if not frames:
                continue
            row = {"object": obj, "split": split, "n": len(frames)}
            if obj != NOCLASS and train:
                row.update(mean_pose_baseline(ds.poses(train), ds.poses(frames)))
            rows.append(row)
    return rows
