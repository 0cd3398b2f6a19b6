import json

import cv2
import numpy as np
import pytest
import torch

from mfpose.data.dataset import read_image_checked
from mfpose.library import object_region
from mfpose.tracker import LibraryTracker, Tracker, TrackerError


def test_one_base_pass_then_only_the_present_objects_heads(library_of_both, tiny_collection):
    tracker = Tracker.load(library_of_both.root)
    assert isinstance(tracker, LibraryTracker) and tracker.object_names == ["mug", "remote"]
    bases = {id(t.net.regressor.base) for t in tracker.trackers.values()}
    assert bases == {id(tracker.base)}  # one shared base instance
    regressors = [m for t in tracker.trackers.values() for m in t.net.modules()]  # made for the CPU, the base once
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in [*regressors, *tracker.base.modules()])
    ds = tiny_collection
    alone = {n: Tracker.load(library_of_both.folder(n), segment=True, presence=False) for n in tracker.object_names}
    for f in ds.select("test")[:6]:
        image = read_image_checked(ds.image_path(f))
        probs = tracker.presence(image)
        assert probs.shape == (2,) and np.all((0 <= probs) & (probs <= 1))
        tracker.presence_threshold = 0.0  # every object looked for: ungated, each found pose is its own tracker's
        tracker.gate_masks = False
        for est in tracker.track(image):
            own = alone[est.object].update(image)
            assert np.allclose(est.raw_pose, own.raw_pose, atol=1e-6) and est.signals["presence"] >= 0
        tracker.gate_masks = True  # gated: the parts of its own tracker's mask that touch its region
        _, cells = tracker.presence_maps(image)
        for est in tracker.track(image):
            region = object_region(cells[tracker.object_names.index(est.object)], image.shape[:2])
            _, parts = cv2.connectedComponents(alone[est.object].update(image).mask.astype(np.uint8), connectivity=8)
            touched = any(((parts == part) & region).any() for part in range(1, parts.max() + 1))
            for part in range(1, parts.max() + 1):
                whole = parts == part
                kept = (whole & region).any() or not touched  # none touches: the mask stands
                assert est.mask[whole].all() if kept else not est.mask[whole].any(), part
            assert not (est.mask & (parts == 0)).any()
        tracker.presence_threshold = 1.01  # nothing present: no object's heads run
        assert tracker.track(image) == [] and set(tracker.last_latency_ms) == {"presence", "total"}
    with pytest.raises(TrackerError, match="RGB uint8"):
        tracker.track(np.zeros((4, 4), np.float32))
    with pytest.raises(TrackerError, match="without refinement"):
        Tracker.load(library_of_both.root, refine=True)


def test_a_changed_base_is_refused(library_of_both):
    path = library_of_both.folder("remote") / "regressor" / "checkpoint.pt"
    state = torch.load(path, weights_only=False)
    key = next(k for k in state["model"] if k.startswith("base."))
    state["model"][key] = state["model"][key] + 1
    torch.save(state, path)
    with pytest.raises(TrackerError, match="not the library's"):
        Tracker.load(library_of_both.root)


def test_evaluation_on_a_multi_object_split(library_of_both, multi_collection, tiny_collection, tmp_path):
    from mfpose.tracker.library_evaluate import evaluate_library

    r = evaluate_library(
        library_of_both.root,
        multi_collection.root,
        tmp_path / "eval",
        ("test", "test2"),
        show_progress=False,
        reference=tiny_collection.root,
    )
    for split in ("test", "test2"):
        for name in ("mug", "remote"):
            e = r["splits"][split]["objects"][name]
            assert e["visible_frames"] > 0 and 0 <= e["found"] <= 1
            for role in ("held", "extra"):
                if "n" in e.get(role, {}):  # both measured on the same frames
                    assert e[role]["library_cm_mean"] >= 0 and e[role]["single_cm_mean"] >= 0
    objects = [r["splits"][s]["objects"][n] for s in ("test", "test2") for n in ("mug", "remote")]
    plain = [e["held"]["plain"] for e in objects if "plain" in e.get("held", {})]
    assert plain and all(p["n"] > 0 and p["single_cm_mean"] >= 0 for p in plain)  # the uncluttered twin frames
    import csv

    rows = list(csv.DictReader((tmp_path / "eval" / "detections.csv").open()))
    assert len(rows) > 20 and {"extra", "held"} <= {row["role"] for row in rows}
    threshold = Tracker.load(library_of_both.root).presence_threshold
    for row in rows:  # an object is found only where its presence passed
        assert 0 <= float(row["presence"]) <= 1
        assert row["found"] == "False" or float(row["presence"]) >= threshold
    assert json.loads((tmp_path / "eval" / "library_eval.json").read_text())["visible"] == 0.01
    assert all(0 <= r["splits"][s]["objects_run_per_frame"] <= 2 for s in ("test", "test2"))
