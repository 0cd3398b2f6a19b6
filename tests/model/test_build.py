"""``mfpose model build`` on a tiny simulated collection: masks in, PLY + card + metrics out, bad input named."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.model import ObjectModel
from mfpose.model.view_features import ViewFeatures

runner = CliRunner(env={"COLUMNS": "240"})


def _labeler_run(tiny_collection, tmp_path):
    """A run folder with masks where a Labeler writes them (the simulator's, standing in for the Labeler's)."""
    run = tmp_path / "run"
    shutil.copytree(tiny_collection.root / "gt_masks", run / "masks" / "images")
    return run


def test_model_build_writes_a_model_near_the_simulated_object(tiny_collection, tmp_path):
    run = _labeler_run(tiny_collection, tmp_path)
    r = runner.invoke(
        app, ["model", "build", str(tiny_collection.root), str(run), "--object", "mug", "--profile", "tiny"]
    )
    assert r.exit_code == 0, r.output
    model = ObjectModel.load(run / "model")
    assert model.card["object"] == "mug" and model.card["views"] > 3
    e = json.loads((run / "metrics.json").read_text())["model"]["evaluation"]
    assert e["model_to_mesh_mm"] < 15 and 0.2 < e["voxel_iou"] <= 1  # 48x85 images, 5 mm voxels: coarse, but the mug
    assert 0.06 < model.card["diameter_m"] < 0.2 and (run / "model" / "points.ply").stat().st_size > 1000
    assert cv2.imread(str(run / "model" / "turntable.png")).shape[0] == 320  # the model's row and the simulator's
    assert 0.8 < model.card["silhouette_scale"] < 1.25  # the refiner's, calibrated on the views
    assert (run / "model" / "retrieval.npz").is_file() and model.card["retrieval_views"] == model.card["views"]
    assert len(ViewFeatures.load(run / "model").poses) == model.card["feature_views"] == model.card["views"]
    assert model.card["config"]["grasp_vote"] == 0.99  # a collection's rounds: the grasp vote is on
    assert "snap" not in model.card  # the tiny profile carves the masks as they are
    plain = ["--object", "mug", "--grasp-vote", "0", "--hand-radius-m", "0.03", "--out", str(tmp_path / "plain")]
    plain += ["--snap-iterations", "2", "--snap-band-px", "1"]
    r = runner.invoke(app, ["model", "build", str(tiny_collection.root), str(run), "--profile", "tiny", *plain])
    assert r.exit_code == 0, r.output
    card = ObjectModel.load(tmp_path / "plain").card
    assert card["config"]["grasp_vote"] == 0 and card["config"]["hand_radius_m"] == 0.03
    assert card["snap"] == {"iterations": 2, "band_px": 1}  # the tracker snaps its masks as these were


def test_the_simulators_masks_are_refused_and_bad_masks_named(tiny_collection, tmp_path):
    data = tiny_collection.root
    r = runner.invoke(app, ["model", "build", str(data), str(tmp_path / "r"), "--masks", str(data / "gt_masks")])
    assert r.exit_code == 1 and "for evaluation only" in r.output, r.output
    r = runner.invoke(app, ["model", "build", str(data), str(tmp_path / "empty")])
    assert r.exit_code == 1 and "no masks here" in r.output, r.output
    run = _labeler_run(tiny_collection, tmp_path)
    frame = tiny_collection.select("train", ["mug"])[0]
    victim = run / "masks" / frame.image.replace(".jpg", ".png")
    cv2.imwrite(str(victim), np.zeros((5, 7), np.uint8))
    r = runner.invoke(app, ["model", "build", str(data), str(run), "--object", "mug", "--profile", "tiny"])
    assert r.exit_code == 1 and f"{victim}: mask is 5x7" in " ".join(r.output.split()), r.output


def test_the_model_is_carved_from_the_runs_segmenter_when_it_has_one(
    object_runs, copy_run, tiny_collection, monkeypatch
):
    from mfpose.data.dataset import read_image_checked
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.segmenter.predict import Segmenter

    ds, run = tiny_collection, copy_run(object_runs["mug"], "mug")
    shutil.rmtree(run / "masks")  # so that only the Segmenter can have carved it
    # a tests-sized Segmenter does not segment 48x85 images: its predictions are the simulator's masks
    truth = {
        read_image_checked(ds.image_path(f), ds.image_size).tobytes(): load_gt_mask(ds.root, f).astype(np.uint8)
        for f in ds.select(["train", "val"], ["mug"])
    }
    monkeypatch.setattr(Segmenter, "predict", lambda self, images: np.stack([truth[i.tobytes()] for i in images]))
    build = ["model", "build", str(ds.root), str(run), "--object", "mug", "--profile", "tiny"]
    r = runner.invoke(app, [*build, "--mask-source", "labeler"])  # the tiny profile's default
    assert r.exit_code == 1 and "no masks here" in r.output, r.output
    r = runner.invoke(app, [*build, "--mask-source", "auto"])
    assert r.exit_code == 0, r.output
    model = ObjectModel.load(run / "model")
    assert model.card["mask_source"] == "segmenter" and model.card["views"] > 3
    assert json.loads((run / "metrics.json").read_text())["model"]["evaluation"]["model_to_mesh_mm"] < 15
    (run / "labeler").mkdir()  # the posed Labeler's masks (a hull's projections) are kept by auto
    (run / "labeler" / "label_log.json").write_text(json.dumps({"method": "posed carving"}))
    r = runner.invoke(app, [*build, "--mask-source", "auto"])
    assert r.exit_code == 1 and "no masks here" in r.output, r.output
    labeler_only = _labeler_run(ds, tmp_path=run.parent / "labeler_only")
    r = runner.invoke(app, [*build[:3], str(labeler_only), *build[4:], "--mask-source", "segmenter"])
    assert r.exit_code == 1 and "no Segmenter here" in r.output and "Traceback" not in r.output, r.output
    r = runner.invoke(app, [*build[:3], str(labeler_only), *build[4:], "--mask-source", "auto"])
    assert r.exit_code == 0 and ObjectModel.load(labeler_only / "model").card["mask_source"] == "labeler", r.output


LMO = Path(__file__).resolve().parents[3] / "shared" / "data" / "lmo-sample"
if not LMO.is_dir():
    LMO = Path("/work/shared/data/lmo-sample")


@pytest.mark.skipif(not (LMO / "test" / "000002").is_dir(), reason="shared/data/lmo-sample is not here")
def test_model_build_on_real_bop_frames_is_near_the_cad_model(tmp_path):
    from mfpose.data.importers.bop import import_bop

    data = tmp_path / "lmo8"
    import_bop(LMO / "test" / "000002", data, 8, models=LMO / "models")
    run = tmp_path / "run"
    r = runner.invoke(
        app, ["model", "build", str(data), str(run), "--masks", str(data / "gt_masks"), "--profile", "tiny"]
    )
    assert r.exit_code == 0, r.output
    e = json.loads((run / "metrics.json").read_text())["model"]["evaluation"]
    assert e["reference"] == "cad" and e["model_to_mesh_mm"] < 6, e  # 34 real posed views of the LM-O driller


def test_views_of_rounds_with_one_grasp_vote_as_one_grasp(tiny_collection):
    """A grasp repeated in a new room holds the object at the same place (its hand hides the same part):
    its rounds' views are one grasp for the grasp vote; an import without kinematics is all one."""
    import dataclasses

    from mfpose.data.dataset import Dataset
    from mfpose.model.build import dataset_views

    ds = Dataset.load(tiny_collection.root)
    first = {}
    for f in ds.frames:
        first.setdefault((f.object, f.round), f)
    mug = [f for (o, _), f in sorted(first.items()) if o == "mug"]
    views, _ = dataset_views(ds, mug, lambda f, image: np.ones(image.shape[:2], bool))
    name = {r.round: r.grasp for r in ds.rounds if r.object == "mug"}
    for f, v in zip(mug, views):
        assert v.grasp == name[f.round] and v.hand is not None
    assert len({v.grasp for v in views}) == len(set(name.values())) < len(views)
    imported = dataclasses.replace(ds, info=dict(ds.info, source="bop"))
    views, _ = dataset_views(imported, mug, lambda f, image: np.ones(image.shape[:2], bool))
    assert all(v.grasp is None and v.hand is None for v in views)
