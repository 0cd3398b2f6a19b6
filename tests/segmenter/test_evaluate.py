import json
import shutil

import pytest

from mfpose.segmenter.evaluate import evaluate_segmenter
from mfpose.segmenter.train import SegmenterError


def test_iou_per_split_beside_the_labelers_latency_and_overlays(tiny_collection, trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    (run / "metrics.json").write_text(json.dumps({"labeler_iou": 0.5}))
    m = evaluate_segmenter(tiny_collection.root, run, overlays=2, latency_repeats=2, show_progress=False)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["labeler_iou"] == 0.5  # merged, not overwritten
    assert metrics["segmenter_iou"] == m["segmenter_iou"]
    assert set(m["segmenter_iou"]) == {"train", "val", "test", "test2", "test2_bg"}
    assert all(0 <= v <= 1 for v in m["segmenter_iou"].values())
    d = m["segmenter"]
    train = d["splits"]["train"]
    assert train["n"] == len(tiny_collection.select("train", ["mug"])) and set(train["objects"]) == {"mug"}
    # the stand-in Labeler masks are the true masks eroded by a pixel: good, not perfect
    assert 0.2 < train["vs_labeler"]["labeler_iou"] < 1 and train["vs_labeler"]["n"] == train["n"]
    assert "vs_labeler" not in d["splits"]["test2"]  # the Labeler does not label test2
    assert train["noclass"]["n"] == len(tiny_collection.select("train", ["noclass"]))
    assert d["latency_ms"] > 0 and d["latency_size"] == [48, 85] and d["weights"].startswith("backbone imagenet")
    folder = run / "segmenter" / "overlays"
    pictures = sorted(p.relative_to(folder).parts[0] for p in folder.rglob("*.png"))
    assert pictures == ["test", "test", "test2", "test2"] and len(d["overlays"]) == 4


def test_without_ground_truth_it_says_so(tiny_collection, trained_run, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_collection.root, data, ignore=shutil.ignore_patterns("gt_masks"))
    with pytest.raises(SegmenterError, match="no gt_masks/ folder"):
        evaluate_segmenter(data, trained_run, show_progress=False)
