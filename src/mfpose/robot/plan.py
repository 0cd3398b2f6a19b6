"""The protocol's targets as files, for a dry run and for users who drive the arm with their own stack.

``mfpose collect plan OUT`` (and ``collect robot --dry-run``) write:

- ``targets.csv``: one row per round and target, in the order the driver visits them: ``object, round,
  environment, grasp, split, position_index, rotation_index, x, y, z, qx, qy, qz, qw`` (the end
  effector's target pose in the robot frame, SPEC §3 conventions) and ``in_workspace``;
- ``plan.json``: the rounds, the origin pose O, the camera model, the workspace and the settings;
- ``targets.png``: the targets seen from above and from the side, with the camera, O and the workspace.

To come back in from your own stack: record one image per reached target and the reached E, and
per round the E with the gripper closed on the object at O (D). Then ``frames.csv`` rows of ``image,
object, round, split, ee_x..ee_qw`` and a rounds file with D go through ``mfpose import folder
--plan OUT`` (labels from E, D and O as the driver computes them), or a bag through ``import rosbag
--rounds``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mfpose.config import CollectConfig
from mfpose.data.dataset import NOCLASS
from mfpose.io import write_json, write_text
from mfpose.robot.protocol import RoundPlan, Workspace, grid_targets, optical_axis

TARGET_COLUMNS = ("object", "round", "environment", "grasp", "split", "position_index", "rotation_index")
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def plan_document(cfg: CollectConfig, camera, plans: list[RoundPlan], origins: dict, workspace: Workspace | None):
    """``(plan.json document, targets (positions, rotations, 7), inside-workspace mask)``."""
    targets = grid_targets(cfg, camera)
    inside = np.ones(targets.shape[:2], bool)
    if workspace is not None:
        inside = np.all((targets[..., :3] >= workspace.low) & (targets[..., :3] <= workspace.high), axis=-1)
    doc = {
        "settings": cfg.to_json(),
        "camera": {
            "K": np.asarray(camera.K).tolist(),
            "camera_to_robot": np.asarray(camera.camera_to_robot).tolist(),
            "image_size": list(camera.image_size),
        },
        "origin_poses": {o: np.asarray(p).tolist() for o, p in origins.items()},
        "workspace": None if workspace is None else {"low": workspace.low, "high": workspace.high},
        "rounds": [
            {
                "object": p.object,
                "round": p.round,
                "environment": p.environment,
                "grasp": p.grasp,
                "split": p.split or "train/val/test",
                **({"hand": p.hand} if p.hand else {}),
                "D": None,  # to fill in: the end effector's pose with the gripper closed on the object at O
            }
            for p in plans
        ],
        "targets_per_round": int(targets.shape[0] * targets.shape[1]),
        "targets_outside_workspace": int((~inside).sum()),
    }
    return doc, targets, inside


def write_plan(
    out: Path, cfg: CollectConfig, camera, plans: list[RoundPlan], origins: dict, workspace: Workspace | None
) -> dict:
    """Write ``targets.csv``, ``plan.json`` and ``targets.png`` into ``out``; returns the plan document."""
    out = Path(out)
    doc, targets, inside = plan_document(cfg, camera, plans, origins, workspace)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*TARGET_COLUMNS, *POSE_COLUMNS, "in_workspace"])
    for p in plans:
        for k in range(targets.shape[0]):
            for j in range(targets.shape[1]):
                row = [p.object, p.round, p.environment, p.grasp or "", p.split or "", k, j]
                w.writerow([*row, *(f"{v:.6f}" for v in targets[k, j]), int(inside[k, j])])
    write_text(out / "targets.csv", buf.getvalue())
    write_json(out / "plan.json", doc)
    plot_targets(out / "targets.png", camera, targets, inside, origins, workspace)
    return doc


def plot_targets(path: Path, camera, targets: np.ndarray, inside: np.ndarray, origins: dict, workspace) -> Path:
    """Top (x-y) and side (x-z) views of the targets (red: outside the workspace), the camera and its
    axis, the origin poses and the workspace box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from mfpose.io import atomic_write

    pts, ok = targets[..., :3].reshape(-1, 3), inside.reshape(-1)
    eye, axis = np.asarray(camera.camera_to_robot[:3], float), optical_axis(camera)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    for ax, (a, b), names in zip(axes, ((0, 1), (0, 2)), (("x", "y"), ("x", "z"))):
        ax.scatter(pts[ok, a], pts[ok, b], s=8, c="tab:blue", label="target")
        if (~ok).any():
            ax.scatter(pts[~ok, a], pts[~ok, b], s=14, c="tab:red", marker="x", label="outside the workspace")
        ax.plot(*eye[[a, b]], "k^", ms=9, label="camera")
        ax.annotate("", eye[[a, b]] + 0.3 * axis[[a, b]], eye[[a, b]], arrowprops={"arrowstyle": "->"})
        for i, o in enumerate(origins.values()):
            ax.plot(o[a], o[b], "gs", ms=7, label="origin O" if i == 0 else None)
        ax.plot(0, 0, "ko", ms=6, label="robot base")
        if workspace is not None:
            lo, hi = np.array(workspace.low), np.array(workspace.high)
            box = Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], fill=False, ls="--", ec="grey")
            ax.add_patch(box)
        ax.set_xlabel(f"{names[0]} (m, robot frame)")
        ax.set_ylabel(f"{names[1]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("from above")
    axes[1].set_title("from the side")
    axes[1].legend(loc="best", fontsize=7)
    fig.suptitle(f"{len(pts)} targets per round; {int((~ok).sum())} outside the workspace")
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)
    return path


def plan_summary(doc: dict) -> str:
    """One line: rounds, targets, objects."""
    objects = sorted({r["object"] for r in doc["rounds"]} - {NOCLASS})
    return (
        f"{len(doc['rounds'])} rounds ({', '.join(objects)} + noclass) x {doc['targets_per_round']} targets; "
        f"{doc['targets_outside_workspace']} outside the workspace"
    )


class StaticSetup:
    """What a plan needs, without connecting to anything: the camera model, origin poses and grasp names.

    A simulated robot is built (it connects to nothing); for a real one they come from its options
    (``origin``, ``grasps``) and the camera's ``calibration`` file (``K``, ``camera_to_robot``,
    ``image_size``).
    """

    def __init__(self, cfg: CollectConfig, hardware):
        from mfpose.robot.adapters.cameras import read_calibration
        from mfpose.robot.arm import parse_pose, read_grasps
        from mfpose.robot.interface import RobotError, build
        from mfpose.robot.protocol import default_grasp_names

        if getattr(hardware.robot, "simulated", False):
            robot = build(hardware.robot, cfg, hardware.robot_options, hardware.robot_spec, "--robot")
            self.camera = robot.camera
            self.origins = {o: robot.origin_pose(o) for o in cfg.objects}
            self.grasp_names = robot.grasp_names
            robot.close()
            return
        options = hardware.camera_options or {}
        K, c2r = read_calibration(options.get("calibration"))
        if K is None or c2r is None:
            raise RobotError(
                "a plan of a real robot needs the camera model: --camera-option calibration=FILE "
                "(JSON with K, camera_to_robot and image_size)"
            )
        size = read_json_size(options["calibration"])
        self.camera = _CameraModel(K, c2r, size)
        origin = hardware.robot_options.get("origin")
        if origin is None:
            raise RobotError("a plan needs the object's origin pose O: --robot-option origin=x,y,z,qx,qy,qz,qw")
        self.origins = {o: parse_pose(origin, "origin") for o in cfg.objects}
        grasps = read_grasps(hardware.robot_options["grasps"]) if hardware.robot_options.get("grasps") else {}
        self.grasp_names = lambda o: list(grasps[o]) if o in grasps else default_grasp_names(o)


class _CameraModel:
    def __init__(self, K, camera_to_robot, image_size):
        self.K, self.camera_to_robot, self.image_size = K, camera_to_robot, image_size


def read_json_size(path) -> tuple[int, int]:
    """``image_size`` ``[H, W]`` of a calibration file (``(0, 0)`` when it does not say)."""
    import json

    size = json.loads(Path(path).read_text()).get("image_size") or [0, 0]
    return int(size[0]), int(size[1])
