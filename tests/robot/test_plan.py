"""The plan's way back in: images taken at the plan's targets by another stack import to the labels the
driver itself would have written."""

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset
from mfpose.data.importers import ImporterError
from mfpose.data.importers.planned import import_planned
from mfpose.data.validate import validate_dataset

runner = CliRunner()


def test_images_from_your_own_stack_import_with_the_drivers_labels(tiny_collection, tmp_path):
    ds = tiny_collection
    args = ["--objects", "mug,remote", "--grid", "6x2", "--image-size", "48x85"]
    assert runner.invoke(app, ["collect", "plan", str(tmp_path / "plan"), *args]).exit_code == 0
    plan = json.loads((tmp_path / "plan" / "plan.json").read_text())
    targets = list(csv.DictReader((tmp_path / "plan" / "targets.csv").open()))
    assert len(targets) == len(plan["rounds"]) * 12

    # "your own stack": the same arm at the same targets; E per image, D per round written by hand
    with pytest.raises(ImporterError, match="has no D"):
        import_planned(tmp_path / "plan", ds.root, tmp_path / "none.csv", tmp_path / "x")
    D = {(r.object, r.round): r.D for r in ds.rounds}
    for r in plan["rounds"]:
        r["D"] = D[(r["object"], r["round"])]
    (tmp_path / "plan" / "plan.json").write_text(json.dumps(plan))
    table = tmp_path / "recorded.csv"
    with table.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "object", "round", "ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw"])
        for f in ds.frames:
            w.writerow([f.image, f.object, f.round, *f.ee_pose])
    r = runner.invoke(
        app, ["import", "folder", str(ds.root), str(table), str(tmp_path / "in"), "--plan", str(tmp_path / "plan")]
    )
    assert r.exit_code == 0, r.output
    back = Dataset.load(tmp_path / "in")
    assert validate_dataset(back.root) == [] and len(back.frames) == len(ds.frames)
    assert np.allclose(back.K, ds.K) and np.allclose(back.camera_to_robot, ds.camera_to_robot)
    by_image = {f.image: f for f in back.frames}
    for f in ds.frames:
        g = by_image["images/" + f.image]  # copied under images/, at the path the table gave
        assert g.object == f.object and g.environment == f.environment
        assert (g.split in ("test2", "test2_bg")) == (f.split in ("test2", "test2_bg"))
        if f.pose is not None:
            assert np.allclose(g.pose, f.pose, atol=1e-6)  # the driver's labels, from E, D and O
