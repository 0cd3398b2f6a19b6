"""mfpose: learn to track the 6-DoF pose of an unseen object from RGB, with no 3D model and no labels."""

__version__ = "0.1.0"

_LAZY = {"Tracker": "mfpose.tracker", "PoseEstimate": "mfpose.tracker", "TrackerError": "mfpose.tracker"}


def __getattr__(name: str):
    """``from mfpose import Tracker``, imported on first use so that ``import mfpose`` stays light (no torch)."""
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mfpose' has no attribute {name!r}")


__all__ = ["Tracker", "PoseEstimate", "TrackerError", "__version__"]
