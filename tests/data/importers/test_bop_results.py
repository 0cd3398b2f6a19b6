"""Sequence splits, training masks and BOP metrics of a BOP import: mfpose beside a BOP results file."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.config import PosedLabelerConfig
from mfpose.data.dataset import Dataset
from mfpose.data.importers import ImporterError, sequence_splits
from mfpose.data.importers.bop import import_bop
from mfpose.data.importers.bop_results import bop_frame_ids, compare_bop, read_bop_results, worst_frames
from mfpose.data.masks import read_mask
from mfpose.geometry import quat_to_matrix
from mfpose.model.posed_masks import label_posed

SAMPLE = Path(__file__).resolve().parents[4] / "shared" / "data" / "lmo-sample"
if not SAMPLE.is_dir():
    SAMPLE = Path("/work/shared/data/lmo-sample")
SCENE, MODELS = SAMPLE / "test" / "000002", SAMPLE / "models"
pytestmark = pytest.mark.skipif(not SCENE.is_dir(), reason="shared/data/lmo-sample is not here")
HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@pytest.mark.parametrize("n", [2, 7, 40, 41])
def test_sequence_splits_alternate_and_blocks(n):
    alt = sequence_splits(n, "alternate", None)
    assert alt[::2] == ["train"] * len(alt[::2]) and alt[1::2] == ["test"] * len(alt[1::2])
    for k in (2, 4):
        if k > n:
            with pytest.raises(ValueError, match="empty"):
                sequence_splits(n, f"blocks:{k}", None)
            continue
        s = sequence_splits(n, f"blocks:{k}", None)
        runs = [s[0]] + [b for a, b in zip(s, s[1:]) if a != b]
        assert len(runs) == k and runs[0] == "train"  # k contiguous blocks, alternating
        sizes = np.diff([0] + [i + 1 for i, (a, b) in enumerate(zip(s, s[1:])) if a != b] + [n])
        assert sizes.max() - sizes.min() <= 1
    for bad in ("blocks:1", "blocks:x", "halves"):
        with pytest.raises(ValueError, match="split"):
            sequence_splits(n, bad, None)


def test_import_alternate_split_follows_the_sequence(tmp_path):
    import_bop(SCENE, tmp_path / "d", 8, split_by="alternate")
    ds = Dataset.load(tmp_path / "d")
    ids = sorted(ds.frames, key=lambda f: int(f.frame_id.split("_")[1]))
    assert [f.split for f in ids] == ["train", "test"] * 20
    with pytest.raises(ImporterError, match="--split"):
        import_bop(SCENE, tmp_path / "e", 8, split_by="blocks:0")
    assert not (tmp_path / "e").exists()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("bopm") / "lmo8"
    import_bop(SCENE, out, 8, models=MODELS, split_by="blocks:4", masks="rendered")
    return out


def test_rendered_training_masks_feed_the_posed_labeler(rendered, tmp_path):
    ds = Dataset.load(rendered)
    assert ds.info["training_masks"] == "rendered" and ds.info["objects"]["obj_000008"]["symmetric"] is False
    doc = label_posed(rendered, tmp_path / "run", PosedLabelerConfig.for_profile("tiny"))
    assert doc["method"] == "dataset masks"
    train = ds.select("train")
    assert set(doc["frames"]) == {f.frame_id for f in train}  # the test frames' poses are never used
    f = train[3]
    own = read_mask(rendered / "masks" / f.image, ds.image_size)
    written = read_mask(tmp_path / "run" / "masks" / f.image, ds.image_size)
    assert np.array_equal(own, written) and own.any()
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["labeler_iou"] == pytest.approx(1.0)  # the rendered masks are what gt_masks/ holds here
    assert (tmp_path / "run" / "figures" / "labeler_posed.png").is_file()


def test_dataset_masks_without_mask_visib_are_refused_before_writing(tmp_path):
    with pytest.raises(ImporterError, match="mask_visib"):
        import_bop(SCENE, tmp_path / "d", 8, masks="dataset")
    with pytest.raises(ImporterError, match="--models"):
        import_bop(SCENE, tmp_path / "d", 8, masks="rendered")
    assert not (tmp_path / "d").exists()


def _write_results(path, rows):
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        for scene, im, obj, score, pose in rows:
            R = quat_to_matrix(pose[3:])
            w.writerow([scene, im, obj, score, " ".join(map(str, R.ravel())), " ".join(map(str, pose[:3] * 1000)), -1])


def test_results_file_keeps_the_best_estimate_and_names_bad_rows(tmp_path):
    good, bad = np.array([0.1, 0, 1, 0, 0, 0, 1.0]), np.array([0.5, 0, 1, 0, 0, 0, 1.0])
    _write_results(tmp_path / "r.csv", [(2, 3, 8, 0.2, bad), (2, 3, 8, 0.9, good), (2, 3, 9, 0.5, bad)])
    r = read_bop_results(tmp_path / "r.csv")
    np.testing.assert_allclose(r[(2, 3, 8)], good)
    assert set(r) == {(2, 3, 8), (2, 3, 9)}
    (tmp_path / "b.csv").write_text(",".join(HEADER) + "\n2,3,8,1,1 0 0,0 0 0,-1\n")
    with pytest.raises(ImporterError, match=r"b\.csv line 2: R must be 9 numbers"):
        read_bop_results(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ImporterError, match="not a BOP results CSV"):
        read_bop_results(tmp_path / "c.csv")


def test_metrics_score_both_methods_on_the_same_frames(rendered, tmp_path):
    ds = Dataset.load(rendered)
    ids = bop_frame_ids(rendered)
    test = [f for f in ds.frames if f.split == "test"]
    truth = {f.frame_id: f.pose for f in test}
    shifted = {k: v + [0.02, 0, 0, 0, 0, 0, 0] for k, v in truth.items()}  # 2 cm off
    # The compared file has every test frame but the first, 4 cm off along z.
    rows = [(*ids[f.frame_id][:2], 8, 1.0, f.pose + [0, 0, 0.04, 0, 0, 0, 0]) for f in test[1:]]
    _write_results(tmp_path / "peer.csv", rows)
    out = compare_bop(ds, {"exact": truth, "shifted": shifted}, {"test": list(truth)}, tmp_path / "peer.csv")
    e = out["splits"]["test"]
    assert e["n"] == len(test) - 1 and e["missing"] == {"exact": 0, "shifted": 0, "peer": 1}
    assert e["exact"]["te_cm_mean"] == pytest.approx(0, abs=1e-9) and e["exact"]["add_10"] == 1.0
    assert e["exact"]["re_deg_mean"] < 1e-3
    assert e["shifted"]["te_cm_median"] == pytest.approx(2.0) and e["peer"]["te_cm_median"] == pytest.approx(4.0)
    # ADD of a pure translation is its length: 2 cm and 4 cm against 10 % of the driller's 26.1 cm.
    assert e["shifted"]["add_10"] == 1.0 and e["peer"]["add_10"] == 0.0
    assert e["peer"]["acc_5cm_5deg"] == 1.0
    assert e["exact"]["te_cm_median_ci95"] == pytest.approx([0, 0], abs=1e-9)  # the same error on every frame
    # each of mfpose's methods less the file's, frame by frame: 2 cm better than its 4 cm on every frame
    paired = e["paired"]["shifted"]
    assert paired["against"] == "peer" and set(e["paired"]) == {"exact", "shifted"}
    assert paired["te_cm_median_diff"] == pytest.approx(-2.0)
    assert paired["te_cm_median_diff_ci95"] == pytest.approx([-2.0, -2.0]) and paired[
        "te_cm_mean_diff"
    ] == pytest.approx(-2)
    # the frames that carry each of mfpose's means, with how much of the object each shows
    worst = e["worst"]["shifted"]["te_cm"]
    assert set(e["worst"]) == {"exact", "shifted"} and len(worst) == 3
    assert worst[0]["value"] == pytest.approx(2.0) and worst[0]["share"] == pytest.approx(1 / e["n"])
    assert all(0 < w["visib_fract"] <= 1 for w in worst)


def test_worst_frames_are_the_largest_errors_with_their_share_of_the_sum():
    errors = {"te_cm": np.array([1.0, 6.0, 2.0, 1.0]), "re_deg": np.array([0.0, 0.0, 0.0, 0.0])}
    worst = worst_frames(["a", "b", "c", "d"], errors, {"b": 0.5}, k=2)
    assert [(w["frame_id"], w["value"], w["share"], w["visib_fract"]) for w in worst["te_cm"]] == [
        ("b", 6.0, 0.6, 0.5),
        ("c", 2.0, 0.2, None),
    ]
    assert [w["share"] for w in worst["re_deg"]] == [0.0, 0.0]  # no error at all: no share, no division by 0


def test_cli_evaluate_compares_a_pipeline_run_with_a_results_file(rendered, tmp_path):
    ds = Dataset.load(rendered)
    ids = bop_frame_ids(rendered)
    run = tmp_path / "run"
    (run / "regressor").mkdir(parents=True)
    (run / "pipeline.json").write_text("{}")
    (run / "config.json").write_text(json.dumps({"data": str(rendered)}))
    (run / "metrics.json").write_text(json.dumps({"splits": {}, "mean_pose_baseline": {}}))
    cols = ["x", "y", "z", "qx", "qy", "qz", "qw"]
    with (run / "regressor" / "predictions.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame_id", "split", "object"] + [f"pred_{c}" for c in cols])
        for f in ds.frames:
            w.writerow([f.frame_id, f.split, f.object, *(f.pose + [0.2, 0, 0, 0, 0, 0, 0])])
    peer = tmp_path / "peer_keypoints_predictions.csv"  # the sample's name: a table column must show it whole
    _write_results(peer, [(*ids[f.frame_id][:2], 8, 1.0, f.pose) for f in ds.frames])
    r = CliRunner().invoke(app, ["evaluate", str(run), "--compare", str(peer)], terminal_width=80)
    assert r.exit_code == 0, r.output
    assert "test: BOP metrics on the same 20 frames" in r.output
    assert "peer_keypoints_predictions" in r.output and "…" not in r.output  # no name, header or number cut at 80
    assert "10 cm" in r.output and "mean pose" in r.output
    said = " ".join(r.output.split())  # the console wraps its lines
    assert "test: regressor less peer_keypoints_predictions on the same 20 frames: te median +20.00 cm" in said, said
    assert "test: regressor's worst positions: " in said and "20.0 cm (5% of the sum" in said
    bop = json.loads((run / "metrics.json").read_text())["bop"]
    assert bop["splits"]["test"]["regressor"]["te_cm_mean"] == pytest.approx(20.0)
    assert bop["splits"]["test"][peer.stem]["add_10"] == 1.0 and bop["splits"]["test"]["regressor"]["add_10"] == 0.0
    assert "train" not in bop["splits"]
    bad = CliRunner().invoke(app, ["evaluate", str(run), "--compare", str(tmp_path / "none.csv")])
    assert bad.exit_code == 1 and "no such BOP results file" in bad.output and "Traceback" not in bad.output


def test_pipeline_labels_a_sequence_without_noclass_frames_with_the_posed_labeler(rendered, tmp_path):
    from mfpose.config import PipelineConfig
    from mfpose.pipeline import PipelineError, plan, resolve

    ds = Dataset.load(rendered)
    cfg = resolve(ds, PipelineConfig(profile="tiny", refine=True, posed_labeler={"radius_m": 0.2}))
    stages = {s.name: s for s in plan(rendered, tmp_path / "run", cfg, tmp_path / "shared", show_progress=False)}
    label = stages["label"].config
    assert label["radius_m"] == 0.2 and label["object"] == "obj_000008" and "cam_threshold" not in label
    bad = resolve(ds, PipelineConfig(profile="tiny", posed_labeler={"cam_threshold": 0.5}))
    with pytest.raises(PipelineError, match="cam_threshold"):
        plan(rendered, tmp_path / "run", bad, tmp_path / "shared", show_progress=False)
