import json
import sys

import numpy as np
import torch
from typer.testing import CliRunner

from mfpose.cli import app

torch.set_num_threads(1)
runner = CliRunner()


def test_tiny_profile_end_to_end(tiny_collection, tmp_path, monkeypatch):
    data, run = str(tiny_collection.root), tmp_path / "run"
    (run).mkdir()
    (run / "metrics.json").write_text(json.dumps({"splits": {"test": {"n": 3}}}))

    # training and labelling must not touch the ground truth: make it unimportable meanwhile
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "mfpose.data.ground_truth", None)
        r = runner.invoke(
            app, ["label", "train", data, str(run), "--setting", "sol", "--object", "mug", "--profile", "tiny"]
        )
        assert r.exit_code == 0, r.output
        assert "trained noclass/mug for 30 steps" in r.output
        r = runner.invoke(app, ["label", "run", data, str(run)])
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["label", "figure", str(run), "mug-r1-00003", "--out", str(tmp_path / "fig.png")])
        assert r.exit_code == 0, r.output
    assert (tmp_path / "fig.png").stat().st_size > 10_000

    from mfpose.labeler import mask_path

    mug = [f for f in tiny_collection.frames if f.object == "mug" and f.split in ("train", "val", "test")]
    import cv2

    for f in mug:
        m = cv2.imread(str(mask_path(run, f)), cv2.IMREAD_GRAYSCALE)
        assert m.shape == tiny_collection.image_size and set(np.unique(m)) <= {0, 255}
    assert not (run / "masks" / "images" / "remote").exists()

    # resumable: a deleted mask is redone, the others are kept
    first = mask_path(run, mug[0])
    mtime = mask_path(run, mug[1]).stat().st_mtime_ns
    first.unlink()
    r = runner.invoke(app, ["label", "run", data, str(run)])
    assert r.exit_code == 0 and first.is_file() and mask_path(run, mug[1]).stat().st_mtime_ns == mtime

    # a changed Algorithm 1 setting relabels everything
    r = runner.invoke(app, ["label", "run", data, str(run), "--kinematic-prior", "--cam-class", "label"])
    assert r.exit_code == 0, r.output
    assert mask_path(run, mug[1]).stat().st_mtime_ns != mtime
    assert json.loads((run / "labeler" / "label_log.json").read_text())["algorithm"]["kinematic_prior"] is True

    r = runner.invoke(app, ["label", "evaluate", data, str(run)])
    assert r.exit_code == 0, r.output
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["splits"] == {"test": {"n": 3}}  # merged, not overwritten
    assert 0 <= metrics["labeler_iou"] <= 1 and 0 <= metrics["cam_iou"] <= 1
    d = metrics["labeler"]
    assert d["splits"]["train"]["objects"]["mug"]["environments"]["wall"]["n"] == len(
        tiny_collection.select("train", ["mug"])
    )
    assert set(d["classifier_accuracy"]) == {"val", "test", "test2"}


def test_cli_errors_are_one_sentence(tiny_collection, tmp_path):
    data = str(tiny_collection.root)
    r = runner.invoke(app, ["label", "train", data, str(tmp_path / "r"), "--object", "pitcher", "--profile", "tiny"])
    assert r.exit_code != 0 and "'pitcher' is not in the dataset" in " ".join(r.output.split())
    r = runner.invoke(app, ["label", "run", data, str(tmp_path / "nothing")])
    assert r.exit_code != 0 and "no Labeler checkpoint" in " ".join(r.output.split())
    r = runner.invoke(app, ["label", "train", data, str(tmp_path / "r"), "--setting", "both", "--profile", "tiny"])
    assert r.exit_code != 0 and "'both' is not one of 'sol'" in " ".join(r.output.split())


def test_label_run_never_writes_outside_the_run(tiny_collection, tiny_run, tmp_path):
    """`label run` wrote a .png beside an image named by absolute path, and follows no link out of RUN (issue 17)."""
    import csv
    import shutil

    victim = tmp_path / "victim.jpg"
    shutil.copyfile(tiny_collection.image_path(tiny_collection.select("test", ["mug"])[0]), victim)
    data, run, outside = tmp_path / "data", tmp_path / "run", tmp_path / "outside"
    shutil.copytree(tiny_collection.root, data)
    shutil.copytree(tiny_run / "labeler", run / "labeler")
    with open(data / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    next(r for r in rows if r["split"] == "test" and r["object"] == "mug")["image"] = str(victim)
    with open(data / "frames.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    r = runner.invoke(app, ["label", "run", str(data), str(run), "--splits", "test", "--threads", "1"])
    assert r.exit_code == 1 and "is absolute" in r.output and "Traceback" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "run", "victim.jpg"]

    outside.mkdir()
    (run / "masks").symlink_to(outside, target_is_directory=True)  # RUN/masks linked out of the run
    r = runner.invoke(app, ["label", "run", str(tiny_collection.root), str(run), "--splits", "test", "--threads", "1"])
    assert r.exit_code == 1 and "not to a file inside" in " ".join(r.output.split()) and "Traceback" not in r.output
    assert not any(outside.iterdir())
