"""No Labeler training or labelling code may read the simulator's ground truth (SPEC §3)."""

import ast
import importlib
import sys
from pathlib import Path

import mfpose.labeler

LABELER = Path(mfpose.labeler.__file__).parent
ALLOWED = {"evaluate.py"}  # evaluation is the one place that compares with ground truth


def test_labeler_modules_do_not_import_ground_truth(imported_modules):
    files = [p for p in LABELER.glob("*.py") if p.name not in ALLOWED]
    assert {p.name for p in files} >= {
        "__init__.py",
        "classifier.py",
        "saliency.py",
        "approximate_mask.py",
        "label.py",
        "figure.py",
    }
    for p in files:
        bad = {n for n in imported_modules(ast.parse(p.read_text())) if "ground_truth" in n}
        assert not bad, f"{p.name} imports {bad}"


def test_labeler_modules_import_with_ground_truth_blocked(monkeypatch):
    names = [
        "mfpose.labeler",
        "mfpose.labeler.classifier",
        "mfpose.labeler.saliency",
        "mfpose.labeler.approximate_mask",
        "mfpose.labeler.label",
        "mfpose.labeler.figure",
    ]
    for n in names:
        monkeypatch.delitem(sys.modules, n, raising=False)
    monkeypatch.setitem(sys.modules, "mfpose.data.ground_truth", None)
    for n in names:
        importlib.import_module(n)
