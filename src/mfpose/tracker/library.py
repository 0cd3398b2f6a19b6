"""``mfpose track LIB SOURCE``: a library's :class:`~mfpose.tracker.tracker.LibraryTracker` through a stream
into a CSV (one row per object found), overlays, a summary and ROS outputs."""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, POSE_COLUMNS
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.io import write_json, write_text
from mfpose.tracker.tracker import LibraryTracker


def track_library(
    tracker: LibraryTracker,
    source,
    out: Path | str,
    overlay: Path | str | None = None,
    camera=None,
    max_frames: int | None = None,
    report: Callable[[str], None] = print,
    progress: bool = True,
    outputs: Sequence = (),
) -> dict:
    """``mfpose track LIB SOURCE``: every frame of ``source`` through ``tracker``; writes ``out`` (CSV: one row
    per object found, ``frame, name, object, x..qw, confidence, presence, run_ms, total_ms``), its summary
    JSON beside it, overlays (every object found drawn on the frame) and each frame's objects found to
    ``outputs`` (ROS bag, rosbridge with :class:`~mfpose.tracker.outputs.LibraryPublished`; closed here),
    stamped as :func:`~mfpose.tracker.track.track` does; returns the summary."""

    from mfpose.tracker.overlay import OverlayWriter, draw_estimate
    from mfpose.tracker.track import camera_for, readable_frames, summary_path

    out = Path(out)
    camera = camera or camera_for(tracker.trackers[tracker.object_names[0]], source)
    writer = OverlayWriter(overlay, fps=source.fps or 10.0) if overlay else None
    rows, records, skipped, last, interrupted = [], [], [], None, False
    tracker.reset()
    t_start = time.perf_counter()
    start_ns, period = time.time_ns(), 1.0 / (source.fps or 10.0)
    try:
        for frame in readable_frames(source, max_frames, report, skipped, progress):
            found = tracker.track(frame.image, dt=1.0 if last is None else float(frame.index - last))
            last, ms = frame.index, tracker.last_latency_ms
            for est in found:
                rows.append(
                    [frame.index, frame.name, est.object, *(f"{v:.6f}" for v in est.pose)]
                    + [f"{est.confidence:.4f}", f"{est.signals['presence']:.4f}"]
                    + [f"{ms[est.object]:.3f}", f"{ms['total']:.3f}"]
                )
            records.append((frame, found, dict(ms)))
            if writer is not None or outputs:
                drawn = frame.image
                for i, est in enumerate(found):
                    obj = tracker.trackers[est.object].object_name
                    drawn = draw_estimate(drawn, est, camera, obj, est.object, line=i)
                if writer is not None:
                    writer.write(frame.name, drawn)
                stamp = frame.stamp if frame.stamp is not None else frame.index * period
                for o in outputs:
                    o.write(frame, found, drawn, start_ns + int(round(stamp * 1e9)))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if writer is not None:
            writer.close()
        for o in outputs:
            o.close()
    wall = time.perf_counter() - t_start
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "name", "object", *POSE_COLUMNS, "confidence", "presence", "run_ms", "total_ms"])
    w.writerows(rows)
    write_text(out, buf.getvalue())
    summary = summarise_library(records, tracker.object_names, wall)
    summary.update(
        {
            "skipped": skipped,
            "interrupted": interrupted,
            "csv": str(out),
            "overlay": overlay and str(overlay),
            "outputs": [o.describe() for o in outputs],
        }
    )
    write_json(summary_path(out), summary)
    return summary


def summarise_library(records: list, names: list[str], wall_s: float) -> dict:
    """Speed, per-object frames found and (for the held object of a dataset frame) accuracy, and how often
    anything was found on noclass frames; ``records`` ``[(SourceFrame, [PoseEstimate], latency_ms)]``."""
    n = len(records)
    s: dict = {"frames": n, "objects": names}
    if not n:
        return s
    total = np.array([ms["total"] for _, _, ms in records])
    s["fps"] = float(1000.0 / total.mean())
    s["wall_fps"] = float(n / wall_s) if wall_s > 0 else None
    s["latency_ms"] = {
        "presence": float(np.mean([ms["presence"] for _, _, ms in records])),
        "total": float(total.mean()),
    }
    s["per_object"] = {}
    for name in names:
        found = [
            (f, next(e for e in ests if e.object == name))
            for f, ests, _ in records
            if any(e.object == name for e in ests)
        ]
        entry: dict = {"frames_found": len(found)}
        runs = [ms[name] for _, _, ms in records if name in ms]
        if runs:
            entry["run_ms"] = float(np.mean(runs))
        held = [f for f, _, _ in records if f.object == name]
        if held:
            entry["held_frames"] = len(held)
            entry["held_found"] = float(
                np.mean([any(e.object == name for e in ests) for f, ests, _ in records if f.object == name])
            )
        labelled = [(f, e) for f, e in found if f.object == name and f.truth is not None]
        if labelled:
            entry["accuracy"] = pose_error_summary(
                np.stack([e.pose for _, e in labelled]), np.stack([f.truth for f, _ in labelled])
            )
        s["per_object"][name] = entry
    absent = [ests for f, ests, _ in records if f.object == NOCLASS]
    if absent:
        s["noclass_frames"] = len(absent)
        s["noclass_any_found"] = float(np.mean([bool(ests) for ests in absent]))
    return s


__all__ = ["track_library", "summarise_library"]
