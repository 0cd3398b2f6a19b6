import importlib.util
import sys
from pathlib import Path

import pytest


def _load_fakes():
    spec = importlib.util.spec_from_file_location("mfpose_test_fakes", Path(__file__).with_name("fakes.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules["mfpose_test_fakes"] = module  # importable by path: --camera mfpose_test_fakes:FakeCamera
    spec.loader.exec_module(module)
    return module


fakes = _load_fakes()


@pytest.fixture
def rig(monkeypatch):
    """A fresh fake rig with ur-rtde, franky and pyrealsense2 fakes installed over it."""
    rig = fakes.Rig()
    monkeypatch.setattr(fakes, "RIG", rig)
    for name, module in fakes.rtde_modules(rig).items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setitem(sys.modules, "franky", fakes.franky_module(rig))
    monkeypatch.setitem(sys.modules, "pyrealsense2", fakes.realsense_module(rig))
    return rig
