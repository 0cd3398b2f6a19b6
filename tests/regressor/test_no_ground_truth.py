"""No Regressor code may read the simulator's ground truth (SPEC §3): it learns from the robot's labels."""

import ast
import importlib
import shutil
import sys
from pathlib import Path

import mfpose.regressor

REGRESSOR = Path(mfpose.regressor.__file__).parent
MODULES = [
    "mfpose.regressor",
    "mfpose.regressor.siblings",
    "mfpose.regressor.crop",
    "mfpose.regressor.predict",
    "mfpose.regressor.train",
    "mfpose.regressor.evaluate",
]


def test_regressor_modules_do_not_import_ground_truth(imported_modules):
    files = list(REGRESSOR.glob("*.py"))
    assert {p.name for p in files} >= {"__init__.py", "siblings.py", "crop.py", "predict.py", "train.py", "evaluate.py"}
    evaluation = ("mfpose.segmenter.evaluate", "mfpose.labeler.evaluate")  # the stages' ground-truth readers
    for p in files:
        bad = {n for n in imported_modules(ast.parse(p.read_text())) if "ground_truth" in n or n.startswith(evaluation)}
        assert not bad, f"{p.name} imports {bad}"


def test_training_and_evaluating_run_without_ground_truth(tiny_collection, tmp_path, monkeypatch):
    from mfpose.config import RegressorConfig

    data = tmp_path / "data"  # the collection without truth.csv and gt_masks/: nothing can read them
    shutil.copytree(tiny_collection.root, data, ignore=shutil.ignore_patterns("truth.csv", "gt_masks"))
    monkeypatch.setattr(mfpose, "regressor", mfpose.regressor)  # the fresh imports below rebind it: undo that too
    for n in MODULES:
        monkeypatch.delitem(sys.modules, n, raising=False)
    monkeypatch.setitem(sys.modules, "mfpose.data.ground_truth", None)  # and importing the readers fails
    train = importlib.import_module("mfpose.regressor.train")
    evaluate = importlib.import_module("mfpose.regressor.evaluate")
    cfg = RegressorConfig.for_profile("tiny", objects="mug", threads=1, iterations=2)
    m = evaluate.evaluate_regressor(train.train_regressor(data, tmp_path / "run", cfg, show_progress=False))
    assert m["splits"]["test"]["n"] > 0
