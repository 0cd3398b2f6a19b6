"""``mfpose track``: a source through a :class:`Tracker` into a per-frame CSV, overlays and a summary.

The CSV has one row per tracked frame: ``frame, name, x, y, z, qx, qy, qz, qw, confidence, lost`` and
the latency of each stage (``<stage>_ms``, ``total_ms``). Unreadable frames are reported by name and
skipped. The summary (also written as JSON beside the CSV, ``<out>.summary.json``) gives the speed
and, for a dataset split, the accuracy and the frame-to-frame jitter of the filtered and of the raw
(unfiltered) poses side by side, and how often noclass frames (object absent) were flagged lost.

Jitter is the mean change of the pose between consecutive tracked frames; with labels, ``error_jitter``
is the mean change of the error (the true motion taken out), the part a filter should remove.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, POSE_COLUMNS
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.geometry import position_error_cm, quat_inverse, quat_multiply, rotation_error_deg
from mfpose.io import write_json, write_text
from mfpose.tracker.held import HeldObject, measures_grasp
from mfpose.tracker.overlay import CameraModel, OverlayWriter, draw_estimate
from mfpose.tracker.tracker import Tracker, TrackerError


def track(
    tracker: Tracker,
    source,
    out: Path | str,
    overlay: Path | str | None = None,
    camera: CameraModel | None = None,
    max_frames: int | None = None,
    report: Callable[[str], None] = print,
    progress: bool = True,
    outputs: Sequence = (),
    held: HeldObject | None = None,
) -> dict:
    """Track every frame of ``source`` (:mod:`mfpose.tracker.sources`); write ``out`` (CSV) and its
    summary JSON, overlays to ``overlay`` (a folder, or a ``.mp4``), and each frame to ``outputs``
    (:mod:`mfpose.tracker.outputs`: ROS bag, rosbridge, Rerun; closed here); returns the summary.

    ``held``: the object is held in the gripper: each frame's pose becomes the held pose
    (:mod:`mfpose.tracker.held`: its grasp from the frames of its round so far that measure it, not lost and their
    Regressor's members agreeing (:func:`~mfpose.tracker.held.measures_grasp`), with their gripper poses, a dataset
    split's or a live robot's), every frame included (the kinematics still place the object).

    Outputs are stamped with the time tracking started plus the frame's own stamp (a live camera's) or
    its index at the source's frame rate (10 fps when it has none), so stamps increase frame by frame.
    """

    out = Path(out)
    camera = camera or camera_for(tracker, source)
    stages = tracker.stages()
    model = tracker.refiner.model if getattr(tracker, "refiner", None) is not None else None
    rows, records, skipped = [], [], []
    writer = OverlayWriter(overlay, fps=source.fps or 10.0) if overlay else None
    tracker.report = tracker.report or report  # a resized input is said where skipped frames are
    tracker.reset()
    t_start, last, interrupted = time.perf_counter(), None, False
    start_ns, period = time.time_ns(), 1.0 / (source.fps or 10.0)
    try:
        grasp = None
        for frame in readable_frames(source, max_frames, report, skipped, progress):
            dt = 1.0 if last is None else float(frame.index - last)
            est = tracker.update(frame.image, dt=dt, ee_pose=frame.ee_pose)  # a dataset's frames know the gripper's
            last = frame.index
            if held is not None:
                if frame.ee_pose is None:
                    raise TrackerError(
                        f"{frame.name}: no gripper pose with the frame; a held object needs a dataset split as source"
                    )
                if frame.grasp != grasp:  # a new round: a new grasp
                    held.reset()
                    grasp = frame.grasp
                if measures_grasp(est.lost, est.members_deg):
                    held.add(est.raw_pose, frame.ee_pose)
                if (pose := held.pose(frame.ee_pose)) is not None:
                    est.pose = pose
            rows.append(
                [
                    frame.index,
                    frame.name,
                    *(f"{v:.6f}" for v in est.pose),
                    f"{est.confidence:.4f}",
                    int(est.lost),
                    *(f"{est.latency_ms.get(s, 0.0):.3f}" for s in stages),
                    f"{est.latency_ms['total']:.3f}",
                ]
            )
            records.append((frame, est))
            if writer is not None or outputs:
                obj = frame.object if frame.object not in (None, NOCLASS) else tracker.object_name
                drawn = draw_estimate(frame.image, est, camera, obj, frame.name, model)
                if writer is not None:
                    writer.write(frame.name, drawn)
                stamp = frame.stamp if frame.stamp is not None else frame.index * period
                for o in outputs:
                    o.write(frame, est, drawn, start_ns + int(round(stamp * 1e9)))
    except KeyboardInterrupt:
        interrupted = True  # keep what was tracked
    finally:
        if writer is not None:
            writer.close()
        for o in outputs:
            o.close()
    wall = time.perf_counter() - t_start
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "name", *POSE_COLUMNS, "confidence", "lost", *(f"{s}_ms" for s in stages), "total_ms"])
    w.writerows(rows)
    write_text(out, buf.getvalue())
    summary = summarise(records, stages, wall, held is not None)
    summary.update(
        {
            "skipped": skipped,
            "interrupted": interrupted,
            "runtime": tracker.runtime,
            "presence_signal": tracker.presence_signal,
            "filter": "held" if held is not None else tracker.filter.name,
            "csv": str(out),
            "overlay": None if overlay is None else str(overlay),
            "outputs": [o.describe() for o in outputs],
        }
    )
    if hasattr(source, "stats"):
        summary["camera"] = source.stats()  # dropped frames, reconnects, why a live stream ended
    write_json(summary_path(out), summary)
    return summary


def readable_frames(source, max_frames: int | None, report: Callable[[str], None], skipped: list, progress: bool):
    """The frames of ``source`` with an image (up to index ``max_frames``), under a progress bar; each
    unreadable one is reported and appended to ``skipped``."""
    from rich.progress import Progress

    total = min(len(source), max_frames) if len(source) and max_frames else (len(source) or max_frames)
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("tracking", total=total or None)
        for frame in source:
            if max_frames is not None and frame.index >= max_frames:
                break
            bar.advance(task)
            if frame.image is None:
                report(f"skipped {frame.name}: {frame.error}")
                skipped.append({"name": frame.name, "error": frame.error})
                continue
            yield frame


def camera_for(tracker: Tracker, source) -> CameraModel | None:
    """The camera model of a dataset source, else the run's (``None`` when neither has one)."""
    return (CameraModel.from_dataset(source.dataset) if source.dataset is not None else None) or tracker.camera


def summary_path(out: Path | str) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".summary.json")


def summarise(records: list, stages: list[str], wall_s: float, held: bool = False) -> dict:
    """Speed, lost counts and (with labels) accuracy and jitter of ``records`` ``[(SourceFrame, PoseEstimate)]``;
    ``held``: their ``pose`` is the held one (reported as ``held``, not ``filtered``)."""
    n = len(records)
    s: dict = {"frames": n, "lost": sum(e.lost for _, e in records)}
    if n:
        total = np.array([e.latency_ms["total"] for _, e in records])
        s["latency_ms"] = {st: float(np.mean([e.latency_ms.get(st, 0.0) for _, e in records])) for st in stages}
        s["latency_ms"]["total"] = float(total.mean())
        s["fps"] = float(1000.0 / total.mean())
        s["wall_fps"] = float(n / wall_s) if wall_s > 0 else None
    kept = [(f, e) for f, e in records if not e.lost]
    refined = any(np.isfinite(e.refined_iou) for _, e in records)  # "raw" is then the refined pose
    kinds = (("held" if held else "filtered", "pose"), ("raw", "raw_pose"), ("regressor", "regressor_pose"))
    kinds = kinds[: 3 if refined else 2]
    s["jitter"] = {key: jitter([getattr(e, attr) for _, e in kept]) for key, attr in kinds}
    labelled = [(f, e) for f, e in records if f.truth is not None]
    if labelled:
        truth = np.stack([f.truth for f, _ in labelled])
        s["accuracy"] = {}
        for key, attr in kinds:
            pred = np.stack([getattr(e, attr) for _, e in labelled])
            s["accuracy"][key] = {**pose_error_summary(pred, truth), **error_jitter(pred, truth)}
        s["object_frames_lost"] = float(np.mean([e.lost for _, e in labelled]))
    absent = [e for f, e in records if f.object == NOCLASS]
    if absent:
        s["noclass_frames"] = len(absent)
        s["noclass_flagged_lost"] = float(np.mean([e.lost for e in absent]))
    return s


def jitter(poses: list) -> dict:
    """Mean frame-to-frame change of consecutive poses: ``{"jitter_cm", "jitter_deg"}`` (empty below 2 poses)."""
    if len(poses) < 2:
        return {}
    p = np.stack(poses)
    return {
        "jitter_cm": float(position_error_cm(p[1:, :3], p[:-1, :3]).mean()),
        "jitter_deg": float(rotation_error_deg(p[1:, 3:], p[:-1, 3:]).mean()),
    }


def error_jitter(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Mean frame-to-frame change of the error of consecutive frames (the true motion taken out):
    of ``pred - truth`` for positions, of ``q_truth⁻¹ q_pred`` for rotations."""
    if len(pred) < 2:
        return {}
    dp = pred[:, :3] - truth[:, :3]
    dq = quat_multiply(quat_inverse(truth[:, 3:]), pred[:, 3:])
    return {
        "error_jitter_cm": float(position_error_cm(dp[1:], dp[:-1]).mean()),
        "error_jitter_deg": float(rotation_error_deg(dq[1:], dq[:-1]).mean()),
    }
