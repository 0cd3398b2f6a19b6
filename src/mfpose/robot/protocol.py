"""The thesis' collection protocol (§4.1, SPEC §3) on any :class:`~mfpose.robot.interface.Robot` and
:class:`~mfpose.robot.interface.Camera`: ``mfpose collect sim`` and ``mfpose collect robot``.

Per object: rounds 1-2 in the "wall" setting with two grasps (split 75/10/15 into train / val / test),
round 3 in the "room" with a third grasp (``test2``), round 4 in the room with round 1's grasp
(``test2_bg``: background shift alone). One noclass round (empty gripper) per setting; the room's is
``test2``. With ``noclass_grasps`` each setting's noclass round is one per object, the empty gripper
closed as that object's grasp closes it, on a share of the targets. Each round: the object sits at
its origin pose O, the robot grasps it and records its end-effector pose D, then visits the conical
grid of targets around the camera's axis; unreachable targets are skipped and counted. Labels are
computed from the recorded E and D only (``relative_object_pose(E, D, O)``); a simulator's true object
poses go to ``truth.csv`` for evaluation.

A round is the unit of work and of resumption: a finished round is saved under ``.rounds/`` and the
dataset manifests are rewritten (atomically) after every round, so a killed collection leaves a valid
dataset of its finished rounds and a rerun does only the rest; a round interrupted midway is redone
whole (its images are removed first: none is lost into the dataset or written twice). Every round
draws its randomness from ``(seed, object, round)`` alone, so the result does not depend on order,
workers or interruptions.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing as mp
import os
import shutil
import signal
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.config import CollectConfig, save_config
from mfpose.data.dataset import HAND_DIR, NOCLASS, Dataset, Frame, Round, frames_csv, new_info, write_hand_points
from mfpose.data.ground_truth import extras_csv, gt_mask_path, gt_objects_path, gt_robot_path, truth_csv
from mfpose.data.paths import frame_output, inside
from mfpose.data.schema import SPLITS
from mfpose.geometry import relative_object_pose
from mfpose.io import LOCK_NAME, json_text, remove_stale_temps, write_image, write_json, write_texts
from mfpose.robot.interface import RobotError

# The nominal "presenting" orientation of the end effector: gripper pointing down (the grid rotates it
# by up to CollectConfig.rotation_range_deg per axis). Held so, an object grasped from above is upright.
NOMINAL_EE = Rotation.from_euler("x", 180, degrees=True)
GRID_DEPTHS_M = (0.62, 0.74, 0.86)  # distances from the camera of the grid's three layers
GRID_SPREAD_DEG = (13.0, 7.0)  # horizontal, vertical half-angles of the grid's 3 x 3 directions


@dataclass(frozen=True)
class RoundPlan:
    object: str
    round: int
    environment: str
    grasp: str | None  # None for noclass
    split: str | None  # None: split 75/10/15 into train/val/test
    hand: str | None = None  # noclass: the object whose grasp the empty gripper copies (None: open)

    @property
    def key(self) -> str:
        return f"{self.object}-r{self.round}"


def training_settings(n: int) -> list[str]:
    """The training settings: the wall, then its turned and re-textured variants ``wall-2``, ``wall-3``, ..."""
    return ["wall", *(f"wall-{k}" for k in range(2, n + 1))]


def plan_rounds(
    objects: list[str],
    grasp_names: Callable[[str], list[str]],
    training_grasps: int = 2,
    training_environments: int = 1,
    noclass_grasps: bool = False,
) -> list[RoundPlan]:
    """The rounds of a collection, in the order they are written.

    ``grasp_names(object)`` lists the robot's grasps: the third is test2's (as in the thesis), the
    others train. Per object, ``max(training_grasps, training_environments)`` training rounds cycle
    through the training grasps and settings; then test2 (the room, the test2 grasp) and test2_bg
    (the room, the first grasp). One noclass round per training setting (``noclass_grasps``: one per
    setting and object, the empty gripper as in that object's grasp), and one in the room (test2).
    """
    settings = training_settings(training_environments)
    plans = []
    for obj in objects:
        g = list(grasp_names(obj))
        if len(g) < max(3, training_grasps + 1):
            raise RobotError(
                f"the protocol needs {max(3, training_grasps + 1)} grasps of the {obj} "
                f"({training_grasps} to train and test2's), the robot names {len(g)}"
            )
        train, test2 = [*g[:2], *g[3:]][:training_grasps], g[2]
        n = max(training_grasps, training_environments)
        plans += [RoundPlan(obj, i + 1, settings[i % len(settings)], train[i % len(train)], None) for i in range(n)]
        plans += [RoundPlan(obj, n + 1, "room", test2, "test2"), RoundPlan(obj, n + 2, "room", train[0], "test2_bg")]
    hands = objects if noclass_grasps else [None]
    plans += [
        RoundPlan(NOCLASS, j * len(hands) + k + 1, env, None, None, hand)
        for j, env in enumerate(settings)
        for k, hand in enumerate(hands)
    ]
    return plans + [RoundPlan(NOCLASS, len(settings) * len(hands) + 1, "room", None, "test2")]


def default_grasp_names(obj: str) -> list[str]:
    """Grasp names for a robot that does not name its own: ``grasp1..8`` (``grasp3`` is test2's)."""
    return [f"grasp{i}" for i in range(1, 9)]


def round_rng(seed: int, *names: object) -> np.random.Generator:
    return np.random.default_rng([seed, *(zlib.crc32(str(n).encode()) for n in names)])


def optical_axis(camera) -> np.ndarray:
    """The camera's viewing direction ``(3,)`` in the robot frame: its own ``optical_axis`` where it
    knows it exactly (the simulator's look-at camera), else the z axis of ``camera_to_robot``."""
    axis = getattr(camera, "optical_axis", None)
    if axis is None:
        axis = Rotation.from_quat(np.asarray(camera.camera_to_robot, float)[3:]).apply([0.0, 0.0, 1.0])
    return np.asarray(axis, float)


def conical_grid(eye: np.ndarray, axis: np.ndarray, n_positions: int) -> np.ndarray:
    """``(n, 3)`` end-effector positions: 3 depths x 3 x 3 directions in a cone around the camera's
    ``axis`` (unit, robot frame) from its centre ``eye``.

    The spread grows with depth, like the camera's frustum, so every target stays in view.
    """
    eye = np.asarray(eye, float)
    right = np.cross(axis, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, axis)
    h_tan, v_tan = np.tan(np.radians(GRID_SPREAD_DEG))
    points = []
    for depth in GRID_DEPTHS_M:
        for v in (-1, 0, 1):
            for h in (-1, 0, 1):
                d = axis + h_tan * h * right + v_tan * v * up
                points.append(eye + depth * d / np.linalg.norm(d))
    return np.array(points[:n_positions])


def grid_targets(cfg: CollectConfig, camera) -> np.ndarray:
    """``(positions, rotations, 7)`` end-effector targets for ``camera`` (``camera_to_robot``, optionally
    ``optical_axis``); each position gets its own seeded rotations."""
    n_pos, n_rot = cfg.grid_shape
    positions = conical_grid(np.asarray(camera.camera_to_robot, float)[:3], optical_axis(camera), n_pos)
    rng = round_rng(cfg.seed, "grid")
    targets = np.zeros((n_pos, n_rot, 7))
    for k in range(n_pos):
        euler = rng.uniform(-cfg.rotation_range_deg, cfg.rotation_range_deg, size=(n_rot, 3))
        euler[0] = 0.0  # the first rotation of every position is the nominal one
        rot = NOMINAL_EE * Rotation.from_euler("xyz", euler, degrees=True)
        targets[k, :, :3] = positions[k]
        targets[k, :, 3:] = rot.as_quat()
    return targets


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box in the robot frame (metres) that every target must lie in."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    @classmethod
    def parse(cls, text: str) -> Workspace:
        """``"xmin,xmax,ymin,ymax,zmin,zmax"``.

        >>> Workspace.parse("0.2,0.9,-0.4,0.4,0.05,0.8").high
        (0.9, 0.4, 0.8)
        """
        try:
            v = [float(x) for x in text.split(",")]
        except ValueError:
            v = []
        if len(v) != 6 or v[0] >= v[1] or v[2] >= v[3] or v[4] >= v[5]:
            raise RobotError(f"--workspace {text!r} must be xmin,xmax,ymin,ymax,zmin,zmax in metres, each min < max")
        return cls((v[0], v[2], v[4]), (v[1], v[3], v[5]))

    def check(self, targets: np.ndarray) -> None:
        """Refuse the first of ``targets`` ``(positions, rotations, 7)`` outside the box, naming it."""
        out = np.any((targets[..., :3] < self.low) | (targets[..., :3] > self.high), axis=-1)
        if out.any():
            k, j = (int(i) for i in np.argwhere(out)[0])
            x, y, z = targets[k, j, :3]
            box = ", ".join(f"{a} {lo:g}..{hi:g}" for a, lo, hi in zip("xyz", self.low, self.high))
            raise RobotError(
                f"target {k * targets.shape[1] + j} (position {k}, rotation {j}) at x={x:.3f}, y={y:.3f}, z={z:.3f} m "
                f"lies outside the workspace ({box}); widen --workspace, or move the camera"
            )


# ----------------------------------------------------------------------------- one round


def collect_round(
    robot,
    camera,
    cfg: CollectConfig,
    plan: RoundPlan,
    out: Path,
    tick: Callable[[int], None],
    ask: Callable[[str], None],
) -> dict:
    """Collect one round into ``out`` with ``robot`` and ``camera``; returns its frames, truth rows and round record."""
    targets = grid_targets(cfg, camera)
    rng = round_rng(cfg.seed, plan.object, plan.round)
    has_object = plan.object != NOCLASS
    O = _origin(robot, plan.object) if has_object else None
    for top in ("images", "gt_masks", "gt_objects", "gt_robot"):
        folder = out / top / plan.object / f"r{plan.round}"
        shutil.rmtree(inside(out, folder.relative_to(out).as_posix(), "a round's images"), ignore_errors=True)
    robot.start_round(plan, rng)
    try:
        D = robot.grasp(plan, ask)
        if has_object and D is None:
            raise RobotError(f"the robot's grasp of the {plan.object} returned no end-effector pose D")
        D = None if D is None else np.asarray(D, float)
        in_hand = getattr(robot, "grasp_in_hand", None)

        labels = [(k, j) for k in range(targets.shape[0]) for j in range(targets.shape[1])]
        n_targets = targets_in_round(cfg, plan)
        if n_targets < len(labels):
            # a seeded subset per training round, from its own stream (the round's draws stay as they are)
            pick = round_rng(cfg.seed, plan.object, plan.round, "targets").choice(len(labels), n_targets, False)
            labels = [labels[i] for i in sorted(pick)]
        if cfg.hz > 0:
            failures, samples = robot.sweep([targets[k, j] for k, j in labels], labels, cfg.hz, cfg.joint_speed, tick)
        else:
            failures, samples = 0, []

        frames, truth, extras, t0 = [], [], [], None
        classes = [NOCLASS, *cfg.objects]

        def record(i: int, label: tuple[int, int]) -> None:
            nonlocal t0
            shot = camera.grab()
            t0 = float(shot.stamp) if t0 is None else t0  # t: seconds since the round's first frame
            E = np.asarray(robot.ee_pose(), float)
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
                position_index=label[0],
                rotation_index=label[1],
                t=float(shot.stamp) - t0,
            )
            write_image(frame_output(out, ".", frame), shot.image, cfg.jpeg_quality)
            if shot.mask is not None:
                write_image(gt_mask_path(out, frame), shot.mask.astype(np.uint8) * 255)
            robot_mask = getattr(shot, "robot_mask", None)
            if cfg.robot_masks and robot_mask is not None:
                write_image(gt_robot_path(out, frame), robot_mask.astype(np.uint8) * 255)
            extra_masks = getattr(shot, "extra_masks", None)
            if extra_masks:  # a multi-object scene: every object's pixels, and the extras' poses
                write_image(gt_objects_path(out, frame), _object_labels(shot.mask, plan.object, extra_masks, classes))
                extras.extend(
                    (frame.frame_id, name, pose.tolist()) for name, pose in robot.extra_object_poses().items()
                )
            frames.append(frame)
            true_pose = getattr(robot, "true_object_pose", None)
            if has_object and true_pose is not None:
                truth.append((frame.frame_id, np.asarray(true_pose(), float)))
            tick(0)  # every frame, a worker's chance to see its parent gone

        if cfg.hz > 0:
            for i, label in enumerate(samples):
                record(i, label)
        else:
            for k, j in labels:
                if robot.move_to(targets[k, j]):
                    record(len(frames), (k, j))
                else:
                    failures += 1
                tick(1)
        robot.release()
    finally:
        robot.end_round()

    _assign_splits(frames, plan, cfg.split_fractions, rng)
    n_targets = len(labels)
    return {
        "frames": [f.row() for f in frames],
        "truth": [(fid, pose.tolist()) for fid, pose in truth],
        "extras": extras,
        "round": Round(
            object=plan.object,
            round=plan.round,
            environment=plan.environment,
            grasp=plan.grasp or "",
            D=None if D is None else D.tolist(),
            targets=n_targets,
            reached=n_targets - failures,
            ik_failures=failures,
            frames=len(frames),
            extra={
                "split": plan.split or "train/val/test",
                "grasp_in_hand": None if in_hand is None else np.asarray(in_hand).tolist(),
                **({"hand": plan.hand} if plan.hand else {}),
            },
        ).to_json(),
    }


def _object_labels(mask, held: str, extra_masks: dict, classes: list[str]) -> np.ndarray:
    """The class-id map of every object in view: the held one's mask and each extra's."""
    labels = np.zeros(next(iter(extra_masks.values())).shape, np.uint8)
    for name, m in extra_masks.items():
        labels[m] = classes.index(name)
    if mask is not None and held != NOCLASS:
        labels[mask] = classes.index(held)
    return labels


def targets_in_round(cfg: CollectConfig, plan: RoundPlan) -> int:
    """How many of the grid's targets a round visits: ``targets_per_round`` for a training round, else all;
    a noclass round in an object's grasp takes its share of its setting's (``noclass_grasps``)."""
    n_pos, n_rot = cfg.grid_shape
    n = n_pos * n_rot
    if plan.split is None and cfg.targets_per_round:
        n = min(cfg.targets_per_round, n)
    if plan.hand is not None:
        n = -(-n // len(cfg.objects))
    return n


def _origin(robot, obj: str) -> np.ndarray:
    origin = getattr(robot, "origin_pose", None)
    if origin is None:
        raise RobotError(f"the robot does not say where the {obj}'s origin pose O is: give it an origin option")
    return np.asarray(origin(obj), float)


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


# ----------------------------------------------------------------------------- the collection


@dataclass(frozen=True)
class Hardware:
    """How to build the robot and the camera (in the main process, or again in each worker):
    ``robot(config, **robot_options)``; the camera named by ``camera_spec`` (see
    :func:`mfpose.robot.adapters.cameras.open_camera`) with ``camera_options``, or the robot's own."""

    robot: Callable
    robot_options: dict
    robot_spec: str = "--robot"
    camera_spec: str | None = None
    camera_options: dict | None = None

    def open(self, cfg: CollectConfig):
        from mfpose.robot.adapters.cameras import open_camera
        from mfpose.robot.arm import NEEDS_ORIGIN, Arm
        from mfpose.robot.interface import build

        if isinstance(self.robot, type) and issubclass(self.robot, Arm) and "origin" not in self.robot_options:
            raise RobotError(NEEDS_ORIGIN)  # before connecting: a collection cannot label without O
        robot = build(self.robot, cfg, self.robot_options, self.robot_spec, "--robot")
        if self.camera_spec is None:
            camera = getattr(robot, "camera", None)
            if camera is None:
                robot.close()
                raise RobotError(f"--robot {self.robot_spec} has no camera of its own: give --camera")
            return robot, camera
        try:
            return robot, open_camera(self.camera_spec, cfg, self.camera_options, for_collection=True)
        except RobotError:
            robot.close()
            raise


def collect(
    cfg: CollectConfig,
    out: Path,
    hardware: Hardware,
    workers: int | None = None,
    show_progress: bool = True,
    ask: Callable[[str], None] | None = None,
    workspace: Workspace | None = None,
) -> Dataset:
    """Run (or resume) a collection into ``out`` and return the dataset.

    A simulated robot's rounds run in up to ``workers`` processes; a real one's run here, in order, with
    ``ask`` prompting the operator (to set up each round's setting and object, and to grasp by hand
    where the robot has no grasp poses).
    """
    out = Path(out)
    cfg.grid_shape  # noqa: B018  (validates --grid)
    robot, camera = hardware.open(cfg)
    try:
        simulated = bool(getattr(robot, "simulated", False))
        if cfg.hz > 0 and not hasattr(robot, "sweep"):
            raise RobotError(
                f"continuous mode (--hz) needs a robot with sweep(); {hardware.robot_spec} collects stop-and-go: "
                "record a bag while it moves and use `mfpose import rosbag --rounds`"
            )
        plans = plan_rounds(
            cfg.objects,
            getattr(robot, "grasp_names", default_grasp_names),
            cfg.training_grasps,
            cfg.training_environments,
            cfg.noclass_grasps,
        )
        origins = {o: _origin(robot, o) for o in cfg.objects}
        c2r, K = np.asarray(camera.camera_to_robot, float), np.asarray(camera.K, float)
        image_size = tuple(int(v) for v in camera.image_size)
        if workspace is not None:
            workspace.check(grid_targets(cfg, camera))
        _check_folder(cfg, out)
        out.mkdir(parents=True, exist_ok=True)
        save_config(out / "collect_config.json", cfg)
        manifest = dict(
            classes=[NOCLASS, *cfg.objects],
            image_size=image_size,
            K=K,
            camera_to_robot=c2r,
            origins=origins,
            source=getattr(robot, "source", "robot"),
            truth=hasattr(robot, "true_object_pose"),
        )
        for folder in (out / ".rounds", out / HAND_DIR):
            if folder.is_dir():
                remove_stale_temps(folder)  # a kill while saving a round or a hand: it is written again
        hand = getattr(robot, "hand_points", None)
        for obj in cfg.objects if hand is not None else ():
            if not (out / HAND_DIR / f"{obj}.ply").is_file():
                write_hand_points(out, obj, hand(obj))
        todo = [p for p in plans if not (out / ".rounds" / f"{p.key}.json").is_file()]
        if todo and simulated:
            robot.close()
            robot = None
            workers = max(1, min(workers or os.cpu_count() or 1, len(todo)))
            _run_parallel(cfg, out, plans, todo, workers, show_progress, hardware, manifest)
        elif todo:
            _run_here(cfg, out, plans, todo, show_progress, robot, camera, ask or _no_operator, manifest)
    finally:
        if robot is not None:
            robot.close()
            camera.close()
    return write_manifests(cfg, out, plans, **manifest)


def _no_operator(message: str) -> None:
    raise RobotError(f"the collection needs an operator ({message.rstrip('.')}) but runs without a prompt")


def _check_folder(cfg: CollectConfig, out: Path) -> None:
    cfg_path = out / "collect_config.json"
    if cfg_path.is_file():
        new = json.loads(json.dumps(cfg.to_json()))
        defaults = json.loads(json.dumps(CollectConfig().to_json()))
        old = {**{k: defaults[k] for k in new if k in defaults}, **json.loads(cfg_path.read_text())}  # older files
        if old != new:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise RobotError(
                f"{out} holds a collection made with other settings ({', '.join(diff)}); use a new folder or the "
                "same settings"
            )
    elif out.exists() and any(p.name not in (LOCK_NAME, "plan") for p in out.iterdir()):  # plan/: a dry run
        raise RobotError(f"{out} is not empty and holds no collection to resume; choose a new folder")


def _round_prompt(plan: RoundPlan) -> str:
    if plan.object != NOCLASS:
        what = f"put the {plan.object} at its origin pose O (grasp {plan.grasp!r} follows)"
    elif plan.hand:
        what = f"empty the gripper (a noclass round in the {plan.hand}'s grasp)"
    else:
        what = "empty the gripper (a noclass round)"
    return f"Round {plan.round} of the {plan.object} in the {plan.environment!r} setting: set it up and {what}."


def _run_here(cfg, out, plans, todo, show_progress, robot, camera, ask, manifest) -> None:
    from mfpose.training import StageProgress

    with StageProgress(show_progress) as prog:
        prog.stage("collecting targets", sum(targets_in_round(cfg, p) for p in todo))
        for plan in todo:
            ask(_round_prompt(plan))
            result = collect_round(robot, camera, cfg, plan, out, prog.advance, ask)
            write_json(out / ".rounds" / f"{plan.key}.json", result)
            write_manifests(cfg, out, plans, **manifest)


_progress_queue = None
_parent_pid = None
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _init_worker(queue, parent_pid: int) -> None:
    """A collection worker dies with its parent: a ``kill -9`` of the collection gives the pool no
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


def _run_unit(args: tuple[CollectConfig, RoundPlan, str, Hardware]) -> str:
    cfg, plan, out, hardware = args
    robot, camera = hardware.open(cfg)
    try:
        result = collect_round(robot, camera, cfg, plan, Path(out), _tick, _no_operator)
    finally:
        robot.close()
        camera.close()
    write_json(Path(out) / ".rounds" / f"{plan.key}.json", result)
    return plan.key


def _run_parallel(cfg, out, plans, todo, workers, show_progress, hardware, manifest) -> None:
    from mfpose.training import StageProgress

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    with StageProgress(show_progress) as prog:
        prog.stage("collecting targets", sum(targets_in_round(cfg, p) for p in todo))
        with ctx.Pool(workers, initializer=_init_worker, initargs=(queue, os.getpid())) as pool:
            pending = pool.imap_unordered(_run_unit, [(cfg, p, str(out), hardware) for p in todo])
            done = 0
            while done < len(todo):
                try:
                    pending.next(timeout=0.2)
                    done += 1
                    write_manifests(cfg, out, plans, **manifest)
                except mp.TimeoutError:
                    pass
                while not queue.empty():
                    prog.advance(queue.get())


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


def write_manifests(
    cfg: CollectConfig,
    out: Path,
    plans: list[RoundPlan],
    classes,
    image_size,
    K,
    camera_to_robot,
    origins,
    source: str,
    truth: bool,
) -> Dataset:
    """Rewrite ``dataset.json``, ``rounds.json``, ``frames.csv`` and (for a simulation) ``truth.csv`` from
    the finished rounds."""
    frames, rounds, true_poses, extras = [], [], [], []
    for plan in plans:
        unit = out / ".rounds" / f"{plan.key}.json"
        if not unit.is_file():
            continue
        doc = json.loads(unit.read_text())
        frames += _frames_from_rows(doc["frames"], classes)
        rounds.append(Round.from_json(doc["round"]))
        true_poses += [(fid, np.array(pose)) for fid, pose in doc["truth"]]
        extras += [(fid, name, np.array(pose)) for fid, name, pose in doc.get("extras", [])]
    info = new_info(
        classes,
        image_size,
        K,
        camera_to_robot,
        origins,
        source=source,
        complete=len(rounds) == len(plans),
        collect_config=cfg.to_json(),
    )
    texts = {}
    if truth:
        texts[out / "truth.csv"] = truth_csv(true_poses)
    if extras:
        texts[out / "extras.csv"] = extras_csv(extras)
    texts[out / "rounds.json"] = json_text({"rounds": [r.to_json() for r in rounds]})
    texts[out / "frames.csv"] = frames_csv(frames)
    texts[out / "dataset.json"] = json_text(info)  # last: its "complete" flag says the rest is written
    write_texts(texts)  # together: a kill while the collection goes on must leave manifests that agree
    return Dataset(root=out, info=info, frames=frames, rounds=rounds)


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
