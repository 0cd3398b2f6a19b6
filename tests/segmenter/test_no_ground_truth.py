"""No Segmenter training, prediction or segmenting code may read the simulator's ground truth (SPEC §3)."""

import ast
import importlib
import sys
from pathlib import Path

import mfpose.segmenter

SEGMENTER = Path(mfpose.segmenter.__file__).parent
ALLOWED = {"evaluate.py"}  # evaluation is the one place that compares with ground truth
MODULES = ["mfpose.segmenter", "mfpose.segmenter.models", "mfpose.segmenter.train", "mfpose.segmenter.predict"]


def test_segmenter_modules_do_not_import_ground_truth(imported_modules):
    files = [p for p in SEGMENTER.glob("*.py") if p.name not in ALLOWED]
    assert {p.name for p in files} >= {"__init__.py", "models.py", "train.py", "predict.py"}
    for p in files:
        tree = ast.parse(p.read_text())
        on_demand = [f for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == "__getattr__"]
        if p.name == "__init__.py":  # the package hands out evaluate_segmenter when asked for it, and nothing else
            assert imported_modules(on_demand[0]) == {
                "mfpose.segmenter.evaluate",
                "mfpose.segmenter.evaluate.evaluate_segmenter",
            }
            tree.body = [n for n in tree.body if n not in on_demand]
        evaluation = ("mfpose.segmenter.evaluate", "mfpose.labeler.evaluate")
        bad = {n for n in imported_modules(tree) if "ground_truth" in n or n.startswith(evaluation)}
        assert not bad, f"{p.name} imports {bad}"


def test_segmenter_modules_import_with_ground_truth_blocked(monkeypatch):
    for n in MODULES:
        monkeypatch.delitem(sys.modules, n, raising=False)
    monkeypatch.setitem(sys.modules, "mfpose.data.ground_truth", None)
    for n in MODULES:
        importlib.import_module(n)


def test_training_and_segmenting_run_with_ground_truth_blocked(tiny_collection, new_run, monkeypatch):
    from mfpose.config import SegmenterConfig

    for n in MODULES:
        monkeypatch.delitem(sys.modules, n, raising=False)
    monkeypatch.setitem(sys.modules, "mfpose.data.ground_truth", None)
    seg = importlib.import_module("mfpose.segmenter")
    seg.train_segmenter(
        tiny_collection.root,
        new_run,
        SegmenterConfig.for_profile("tiny", object="mug", iterations=2),
        show_progress=False,
    )
    assert seg.segment_dataset(new_run, tiny_collection.root, ["test"], show_progress=False)["skipped"] == {}
    assert seg.Segmenter.load(new_run).classes == ["background", "mug"]
