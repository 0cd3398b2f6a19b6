"""The object held in the gripper: one grasp for every frame, from the images and the robot's kinematics.

While the robot holds the object, the transform from its gripper to the object does not change. A label
pose is ``L = O^-1 E D^-1 O`` (``E`` the gripper's pose in the robot's frame, ``O`` the object's origin pose,
``D`` the round's grasp record; the labels the collection computes, tested against the simulator's truth), so
each frame's estimated label pose ``L_i`` measures that one transform, ``G_i = E_i^-1 O L_i O^-1``.
:func:`robust_grasp` takes the geodesic medoid of their rotations, then the chordal mean of those within
``inlier_deg`` of it, and the position that puts the object, so turned, where the frames saw it: frames whose pose
is off by a wrong turn of the object (a mug's handle it cannot see) do not move it. Given the camera's place, the
position is triangulated: one image measures the object's place across its line of sight far better than along
it (a silhouette's size is its depth), and as the robot turns the object the lines of sight turn in the gripper's
frame, so each frame's error along its own is left out (weighted ``DEPTH_WEIGHT``); without, the median. A frame's
held pose is ``O^-1 E G O``: every frame of the grasp gets the one error of ``G`` instead of its own.

:class:`HeldObject` does this online, from the frames so far (``mfpose track --held``: each tracked frame's
``raw_pose`` with its gripper pose);
:func:`held_poses` offline for a whole split, each frame from the frames of its grasp up to it (the same
causal estimate). A new grasp (the next round of a collection) needs :meth:`HeldObject.reset`.

>>> O = np.array([0.5, 0, 0.2, 0, 0, 0, 1.0]); G = np.array([0, 0, 0.05, 0, 0, np.sin(0.15), np.cos(0.15)])
>>> E = [np.array([0.4, 0.1 * i, 0.3, 0, 0, 0, 1.0]) for i in range(3)]
>>> held = HeldObject(O); held.add(label_from_grasp(E[0], G, O), E[0])
>>> bool(np.allclose(held.pose(E[2]), label_from_grasp(E[2], G, O)))
True
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from itertools import groupby
from pathlib import Path

import numpy as np

from mfpose.geometry import pose_compose, pose_inverse, quat_average, quat_to_matrix, relative_object_pose

# a frame's position error along its line of sight counts this much of its error across it in the triangulated
# grasp (0 would leave a grasp seen along one line of sight undetermined). Seed-0 refined poses: the mug's test2
# held 2.42 cm with the median, 0.84 at 0.03, 0.69 at 0.01, 0.61 at 0 (RESULTS, session 32)
DEPTH_WEIGHT = 0.01
# a frame whose Regressor members (RegressorConfig.members) lie further than this from their mean turn measures
# nothing of the grasp: its turn is in doubt. Chosen on val (seed-0 mug, three members, refined: val 1.91 -> 1.78
# deg, test 3.51 -> 3.22, test2 8.71 -> 7.49, test2_bg 1.55 -> 1.56; RESULTS, session 32)
DOUBTFUL_SPREAD_DEG = 8.0


def measures_grasp(lost: bool, members_deg: float) -> bool:
    """Whether a frame measures the grasp: not lost, and its Regressor's members (``inf`` without members) within
    ``DOUBTFUL_SPREAD_DEG`` of their mean."""
    return not lost and not (np.isfinite(members_deg) and members_deg > DOUBTFUL_SPREAD_DEG)


def check_kinematics(ds) -> None:
    """A :class:`~mfpose.data.schema.DatasetError` for a dataset whose gripper poses are no robot's: a held pose
    made from them would be the label itself."""
    from mfpose.data.schema import DatasetError

    if not ds.has_kinematics:
        raise DatasetError(
            f"{ds.root}: an 'import {ds.info['source']}' dataset has no gripper poses of a robot (its frames.csv "
            "repeats the labels there); the held pose needs a robot's collection"
        )


def grasp_from_label(pose: np.ndarray, ee_pose: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The gripper-to-object transform ``(..., 7)`` ``E^-1 O L O^-1`` that label poses ``L`` imply (broadcast)."""
    return pose_compose(pose_inverse(ee_pose), pose_compose(origin, pose_compose(pose, pose_inverse(origin))))


def label_from_grasp(ee_pose: np.ndarray, grasp: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The label poses ``(..., 7)`` ``O^-1 E G O`` of the object held by ``grasp`` at gripper poses ``E``
    (broadcast): the collection's label with ``D = G^-1``."""
    return relative_object_pose(ee_pose, pose_inverse(grasp), origin)


def robust_grasp(
    poses: np.ndarray,
    ee_poses: np.ndarray,
    origin: np.ndarray,
    inlier_deg: float = 20.0,
    camera: np.ndarray | None = None,
) -> np.ndarray:
    """One grasp ``(7,)`` from frames' label poses ``(N, 7)`` at gripper poses ``(N, 7)``. Its rotation: the
    geodesic medoid of the grasps' rotations the frames imply, refined to the chordal mean of those within
    ``inlier_deg`` of it (three rounds). Its position: from the positions that put the object, so turned, where
    each frame saw it (not the frames' own grasps, whose positions carry each frame's error in turn times the lever
    from the robot's base to the object: 5 deg at 0.5 m, 4 cm): with ``camera`` (the camera's pose in the robot's
    frame, ``camera_to_robot`` (7,)) the least-squares position where each one's error along its frame's line of
    sight weighs ``DEPTH_WEIGHT`` of its error across it, else their median."""
    poses, ee_poses = np.asarray(poses, np.float64), np.asarray(ee_poses, np.float64)
    if poses.ndim != 2 or poses.shape[1:] != (7,) or not len(poses) or ee_poses.shape != poses.shape:
        raise ValueError(f"poses {poses.shape} and gripper poses {ee_poses.shape} must be (N, 7) with N >= 1")
    q = grasp_from_label(poses, ee_poses, origin)[:, 3:]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    apart = np.abs(q @ q.T)  # (N, N) |cos| of half the angles between the measurements: larger is nearer
    mean = q[int(np.argmax(np.median(apart, axis=1)))]
    for _ in range(3):
        near = np.degrees(2 * np.arccos(np.clip(np.abs(q @ mean), 0, 1))) <= inlier_deg
        mean = quat_average(q[near]) if near.any() else mean
    turned = label_from_grasp(ee_poses, np.concatenate([np.zeros(3), mean]), origin)[:, 3:]
    positions = grasp_from_label(np.concatenate([poses[:, :3], turned], axis=1), ee_poses, origin)[:, :3]
    if camera is None:
        return np.concatenate([np.median(positions, axis=0), mean])
    return np.concatenate([triangulated(positions, poses, ee_poses, origin, np.asarray(camera, np.float64)), mean])


def triangulated(
    positions: np.ndarray, poses: np.ndarray, ee_poses: np.ndarray, origin: np.ndarray, camera: np.ndarray
) -> np.ndarray:
    """The grasp position ``(3,)`` nearest the frames' ``positions`` ``(N, 3)`` (gripper frame) across their lines of
    sight: the rays from the camera (``camera_to_robot`` (7,)) to the object where each frame's label pose ``(N, 7)``
    put it, turned into the gripper's frame at ``ee_poses`` ``(N, 7)``; along them each error counts
    ``DEPTH_WEIGHT``."""
    seen = pose_compose(origin[None], poses)[:, :3] - camera[:3]  # camera to object, robot frame
    ray = np.einsum("nji,nj->ni", quat_to_matrix(ee_poses[:, 3:]), seen)  # in the gripper's frame
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    weights = np.eye(3)[None] - (1 - DEPTH_WEIGHT) * ray[:, :, None] * ray[:, None, :]  # (N, 3, 3)
    return np.linalg.solve(weights.sum(0), np.einsum("nij,nj->i", weights, positions))


class HeldObject:
    """The grasp of the held object from the frames so far: :meth:`add` each frame's label pose with its gripper
    pose; :meth:`pose` gives the held label pose at a gripper pose (``None`` before the first frame).
    ``window``: keep only the last this many measurements (a grasp that slips, and a bounded cost: 300 take about
    4 ms a frame on 2 cores); ``None``: all since :meth:`reset`. ``camera``: the camera's pose in the robot's frame
    (``camera_to_robot`` (7,)), to triangulate the grasp's position (:func:`robust_grasp`).
    """

    def __init__(
        self,
        origin: np.ndarray,
        inlier_deg: float = 20.0,
        window: int | None = 300,
        camera: np.ndarray | None = None,
    ):
        origin = np.asarray(origin, np.float64)
        if origin.shape != (7,) or (camera is not None and np.shape(camera) != (7,)):
            raise ValueError(f"origin and camera must be poses (7,), not {origin.shape} and {np.shape(camera)}")
        self.origin, self.inlier_deg, self.window = origin, inlier_deg, window
        self.camera = None if camera is None else np.asarray(camera, np.float64)
        self.measured: list[tuple[np.ndarray, np.ndarray]] = []  # (label pose, gripper pose) per frame
        self.grasp: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the grasp (the object was put down or grasped again)."""
        self.measured, self.grasp = [], None

    def add(self, pose: np.ndarray, ee_pose: np.ndarray) -> None:
        """One frame's label pose ``(7,)`` measured at the gripper pose ``ee_pose`` ``(7,)``."""
        self.measured.append((np.asarray(pose, np.float64), np.asarray(ee_pose, np.float64)))
        if self.window is not None:
            self.measured = self.measured[-self.window :]
        poses, ee_poses = (np.stack(m) for m in zip(*self.measured))
        self.grasp = robust_grasp(poses, ee_poses, self.origin, self.inlier_deg, self.camera)

    def pose(self, ee_pose: np.ndarray) -> np.ndarray | None:
        """The held object's label pose ``(7,)`` at the gripper pose ``ee_pose``; ``None`` with no grasp yet."""
        if self.grasp is None:
            return None
        return label_from_grasp(np.asarray(ee_pose, np.float64), self.grasp, self.origin)


def held_poses(
    poses: np.ndarray,
    ee_poses: np.ndarray,
    origin: np.ndarray,
    grasps: Sequence[Hashable],
    used: np.ndarray | None = None,
    inlier_deg: float = 20.0,
    camera: np.ndarray | None = None,
) -> np.ndarray:
    """Each frame's held label pose ``(N, 7)``, from the frames of its grasp up to and including it, in the order
    given (the order they were seen). ``grasps``: each frame's grasp (a collection's round); ``used`` ``(N,)``
    bool: the frames whose pose measures the grasp (not lost); a frame before its grasp's first measurement keeps
    its own pose; ``camera``: as :class:`HeldObject`'s."""
    poses, ee_poses = np.asarray(poses, np.float64), np.asarray(ee_poses, np.float64)
    if poses.shape != ee_poses.shape or poses.ndim != 2 or poses.shape[1:] != (7,) or len(grasps) != len(poses):
        raise ValueError(f"poses {poses.shape}, gripper poses {ee_poses.shape} and {len(grasps)} grasps must agree")
    used = np.ones(len(poses), bool) if used is None else np.asarray(used, bool)
    held: dict[Hashable, HeldObject] = {}
    out = poses.copy()
    for i, key in enumerate(grasps):
        h = held.setdefault(key, HeldObject(origin, inlier_deg, camera=camera))
        if used[i]:
            h.add(poses[i], ee_poses[i])
        if h.grasp is not None:
            out[i] = h.pose(ee_poses[i])
    return out


def evaluate_held(ds, predictions: Path | str, prefix: str = "refined", inlier_deg: float = 20.0) -> dict:
    """Per split, the errors (:func:`~mfpose.evaluation.evaluate.split_metrics`) of the held poses made from a
    ``predictions.csv``'s ``<prefix>_*`` poses (:func:`held_poses`: each frame from the frames of its round up to
    it, in the dataset's order, those that do not measure it left out (:func:`measures_grasp`), the position
    triangulated with the dataset's camera pose) with the gripper poses of ``ds`` (a
    :class:`~mfpose.data.dataset.Dataset`); a :class:`~mfpose.data.schema.DatasetError` names a dataset without
    them."""
    from mfpose.data.contact_sheet import labels_to_camera
    from mfpose.data.importers.bop_results import read_predictions
    from mfpose.data.schema import DatasetError
    from mfpose.evaluation.evaluate import split_metrics

    check_kinematics(ds)
    poses, splits = read_predictions(predictions, prefix)
    unmeasured = _unmeasured_frames(Path(predictions))
    frames = {f.frame_id: f for f in ds.frames}
    out = {}
    for split, ids in splits.items():
        chosen = sorted((frames[i] for i in ids if i in frames), key=lambda f: (f.object, f.round, f.t))
        held = []
        for obj, group in groupby(chosen, key=lambda f: f.object):
            group = list(group)
            origin = ds.origin_pose(obj)
            if origin is None or any(f.ee_pose is None or not np.isfinite(f.ee_pose).all() for f in group):
                raise DatasetError(
                    f"{ds.root}: no gripper pose or origin of {obj!r} for the {split} frames; the held pose needs both"
                )
            used = np.array([f.frame_id not in unmeasured for f in group])
            poses_of = np.stack([poses[f.frame_id] for f in group])
            ee = np.stack([f.ee_pose for f in group])
            grasps = [f.round for f in group]
            held.append(held_poses(poses_of, ee, origin, grasps, used, inlier_deg, ds.camera_to_robot))
        if held:
            out[split] = split_metrics(
                np.concatenate(held), np.stack([f.pose for f in chosen]), labels_to_camera(ds, chosen)
            )
    return out


def _unmeasured_frames(path: Path) -> set[str]:
    """The frames of a refine stage's ``predictions.csv`` that do not measure the grasp (:func:`measures_grasp`: its
    ``lost`` and ``members_deg`` columns; every frame measures without them)."""
    import csv

    with path.open(newline="") as fh:
        return {
            r["frame_id"]
            for r in csv.DictReader(fh)
            if not measures_grasp(r.get("lost") == "1", float(r.get("members_deg") or "inf"))
        }
