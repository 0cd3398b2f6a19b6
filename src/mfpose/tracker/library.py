"""The library's tracker: several objects in one frame, the cost growing with the objects present.

Per frame::

    presence    one pass of the shared frozen base on the raw image, pooled -> every object's presence
                probability (:class:`~mfpose.library.PresenceHeads`, one matrix product)
    objects     for each object at or above ``presence_threshold``: its own :class:`Tracker`, i.e. its
                Segmenter's mask (the region; lost below the mask's confidence), its Regressor siblings
                (on the shared base instance), its filter

An object is found when its presence passes and its mask is not lost; :meth:`LibraryTracker.track`
returns one :class:`PoseEstimate` per object found (``est.object``; ``est.signals["presence"]``). An
object not run on a frame has its filter reset, so it restarts from a fresh measurement when it comes back.

    >>> tracker = Tracker.load("lib")                    # doctest: +SKIP
    >>> [(e.object, e.pose[:3]) for e in tracker.track(image)]   # doctest: +SKIP
"""

from __future__ import annotations

import copy
import csv
import io
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mfpose.data.dataset import NOCLASS, POSE_COLUMNS
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.io import write_json, write_text
from mfpose.tracker.filters import PoseFilter
from mfpose.tracker.tracker import PoseEstimate, Tracker, TrackerError, check_image


class LibraryTracker:
    """Track every object of a library (:meth:`load`) in each frame: :meth:`track` ``(image) -> [PoseEstimate]``.

    ``trackers`` maps each object to its own :class:`Tracker` (all reading one ``base`` instance),
    ``heads`` are the stacked presence units on ``base``'s pooled features of the image at ``input_size``.
    ``last_latency_ms`` holds the last frame's ``presence`` ms, each object run's ms and the ``total``.
    """

    def __init__(
        self,
        trackers: dict[str, Tracker],
        base: torch.nn.Module,
        heads,
        input_size: tuple[int, int],
        presence_threshold: float = 0.5,
    ):
        if list(trackers) != list(heads.names):
            raise TrackerError(f"the presence heads name {heads.names}, the trackers {list(trackers)}")
        self.trackers, self.base, self.heads = trackers, base.eval(), heads
        self.input_size, self.presence_threshold = tuple(input_size), presence_threshold
        self.last_latency_ms: dict[str, float] = {}
        self.report: Callable[[str], None] | None = None

    @property
    def object_names(self) -> list[str]:
        return list(self.trackers)

    @classmethod
    def load(
        cls,
        root: Path | str,
        filter: PoseFilter | str = "none",
        lost_threshold: float = 0.5,
        mask_reference: float = 0.01,
        data: Path | str | None = None,
        on_size_mismatch: str = "resize",
        report: Callable[[str], None] | None = None,
        presence_threshold: float | None = None,
        objects: list[str] | None = None,
    ) -> LibraryTracker:
        """The tracker of the library at ``root`` (``objects``: a subset of its objects, default all).

        ``presence_threshold`` defaults to the one each object was added with (the largest, if they differ).
        """
        from mfpose.library import Library, LibraryError, weights_hash

        try:
            lib = Library.open(root)
            names = lib.names if objects is None else list(objects)
            if not names:
                raise LibraryError(f"{root}: the library holds no object yet; add one with `mfpose library add`")
            heads = lib.presence_heads(names)
            cards = {n: lib.card(n) for n in names}
        except LibraryError as e:
            raise TrackerError(str(e)) from None
        trackers: dict[str, Tracker] = {}
        base = None
        for name in names:
            t = Tracker.load(
                lib.folder(name),
                filter=copy.deepcopy(filter),
                segment=True,
                presence=False,
                lost_threshold=lost_threshold,
                mask_reference=mask_reference,
                data=data,
                on_size_mismatch=on_size_mismatch,
                report=report,
            )
            t.object_name = cards[name]["object"]
            own = t.net.regressor.base
            if weights_hash(own) != lib.base.weights_sha256:
                raise TrackerError(
                    f"{lib.folder(name)}: its Regressor's base is not the library's ({lib.base.describe()}); "
                    f"the folder was changed after it was added"
                )
            if base is None:
                base = own
            t.net.regressor.base = base  # one instance: one copy of the weights, whatever the objects known
            trackers[name] = t
        threshold = presence_threshold
        if threshold is None:
            threshold = max(float(c.get("presence", {}).get("threshold", 0.5)) for c in cards.values())
        tracker = cls(trackers, base, heads, lib.base.input_size, threshold)
        tracker.report = report
        return tracker

    def reset(self) -> None:
        for t in self.trackers.values():
            t.reset()

    @torch.no_grad()
    def presence(self, image: np.ndarray) -> np.ndarray:
        """Every object's presence probability ``(K,)`` for an RGB uint8 image ``(H, W, 3)``."""
        from mfpose.library import pooled_features

        check_image(image)
        x = torch.tensor(image).permute(2, 0, 1)[None].float().div_(255)
        if tuple(x.shape[-2:]) != self.input_size:
            x = F.interpolate(x, size=self.input_size, mode="area")
        return self.heads(pooled_features(self.base(x)))[0].numpy()

    def track(self, image: np.ndarray, dt: float = 1.0) -> list[PoseEstimate]:
        """One :class:`PoseEstimate` per object found in an RGB uint8 image ``(H, W, 3)``."""
        t0 = time.perf_counter()
        probs = self.presence(image)
        ms = {"presence": 1000 * (time.perf_counter() - t0)}
        found = []
        for name, p in zip(self.trackers, probs):
            t = self.trackers[name]
            if p < self.presence_threshold:
                t.reset()  # out of view: its filter restarts when it comes back
                continue
            est = t.update(image, dt)
            est.object = name
            est.signals["presence"] = float(p)
            ms[name] = est.latency_ms["total"]
            if not est.lost:
                found.append(est)
        ms["total"] = 1000 * (time.perf_counter() - t0)
        self.last_latency_ms = ms
        return found


def track_library(
    tracker: LibraryTracker,
    source,
    out: Path | str,
    overlay: Path | str | None = None,
    camera=None,
    max_frames: int | None = None,
    report: Callable[[str], None] = print,
    progress: bool = True,
) -> dict:
    """``mfpose track LIB SOURCE``: every frame of ``source`` through ``tracker``; writes ``out`` (CSV: one row
    per object found, ``frame, name, object, x..qw, confidence, presence, run_ms, total_ms``), its summary
    JSON beside it and overlays (every object found drawn on the frame); returns the summary."""
    from rich.progress import Progress

    from mfpose.tracker.overlay import OverlayWriter, draw_estimate
    from mfpose.tracker.track import camera_for, summary_path

    out = Path(out)
    camera = camera or camera_for(tracker.trackers[tracker.object_names[0]], source)
    writer = OverlayWriter(overlay, fps=source.fps or 10.0) if overlay else None
    rows, records, skipped, last, interrupted = [], [], [], None, False
    tracker.reset()
    t_start = time.perf_counter()
    total = min(len(source), max_frames) if len(source) and max_frames else (len(source) or max_frames)
    try:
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
                found = tracker.track(frame.image, dt=1.0 if last is None else float(frame.index - last))
                last, ms = frame.index, tracker.last_latency_ms
                for est in found:
                    rows.append(
                        [frame.index, frame.name, est.object, *(f"{v:.6f}" for v in est.pose)]
                        + [f"{est.confidence:.4f}", f"{est.signals['presence']:.4f}"]
                        + [f"{ms[est.object]:.3f}", f"{ms['total']:.3f}"]
                    )
                records.append((frame, found, dict(ms)))
                if writer is not None:
                    drawn = frame.image
                    for est in found:
                        drawn = draw_estimate(drawn, est, camera, tracker.trackers[est.object].object_name, est.object)
                    writer.write(frame.name, drawn)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if writer is not None:
            writer.close()
    wall = time.perf_counter() - t_start
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "name", "object", *POSE_COLUMNS, "confidence", "presence", "run_ms", "total_ms"])
    w.writerows(rows)
    write_text(out, buf.getvalue())
    summary = summarise_library(records, tracker.object_names, wall)
    summary.update(
        {"skipped": skipped, "interrupted": interrupted, "csv": str(out), "overlay": overlay and str(overlay)}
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


__all__ = ["LibraryTracker", "track_library", "summarise_library"]
