"""The runtime tracker (SPEC §8): image stream -> segment -> regress -> filtered pose, confidence, lost flag.

- :mod:`~mfpose.tracker.tracker`: :class:`Tracker` (``Tracker.load(RUN)``, ``update(image) -> PoseEstimate``), and
  :class:`LibraryTracker` (``Tracker.load(LIB)``, ``track(image) -> [PoseEstimate]``, one per object found).
- :mod:`~mfpose.tracker.library`: ``mfpose track LIB``;
  :mod:`~mfpose.tracker.library_evaluate`: ``mfpose library evaluate``.
- :mod:`~mfpose.tracker.filters`: temporal filters on SE(3) (SLERP smoothing, constant velocity).
- :mod:`~mfpose.tracker.sources`: folders, videos, cameras and dataset splits as frame streams.
- :mod:`~mfpose.tracker.overlay`: mask and pose-axes overlays, as images or video.
- :mod:`~mfpose.tracker.export`: the runtime networks to ONNX (onnxruntime) or TorchScript.
- :mod:`~mfpose.tracker.track`: ``mfpose track``: a source through a tracker into CSV, overlays, summary.
- :mod:`~mfpose.tracker.bench`: ``mfpose bench``: speed of the runtime configurations on this machine.
"""

from mfpose.tracker.filters import ConstantVelocityFilter, PoseFilter, SlerpFilter, make_filter
from mfpose.tracker.tracker import LibraryTracker, PoseEstimate, Tracker, TrackerError

__all__ = [
    "Tracker",
    "LibraryTracker",
    "PoseEstimate",
    "TrackerError",
    "PoseFilter",
    "SlerpFilter",
    "ConstantVelocityFilter",
    "make_filter",
]
