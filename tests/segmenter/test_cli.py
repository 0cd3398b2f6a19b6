import json
import shutil
import sys

from typer.testing import CliRunner

from mfpose.cli import app

runner = CliRunner()


def _text(result) -> str:
    return " ".join(result.output.split())  # rich wraps long lines


def test_train_run_evaluate(tiny_collection, new_run, monkeypatch, tmp_path):
    data, run = str(tiny_collection.root), str(new_run)
    with monkeypatch.context() as m:  # training and segmenting must not touch the ground truth
        m.setitem(sys.modules, "mfpose.data.ground_truth", None)
        r = runner.invoke(
            app, ["segment", "train", data, run, "--object", "mug", "--profile", "tiny", "--iterations", "3"]
        )
        assert r.exit_code == 0, r.output
        assert "trained the Segmenter (background/mug) for 3 steps" in _text(
            r
        ) and "weights: backbone imagenet" in _text(r)
        r = runner.invoke(app, ["segment", "run", data, run, "--splits", "test,test2"])
        assert r.exit_code == 0, r.output
    n = len([f for f in tiny_collection.select(["test", "test2"]) if f.object in ("mug", "noclass")])
    assert f"segmented {n} images of test, test2" in _text(r)
    r = runner.invoke(app, ["segment", "evaluate", data, run, "--overlays", "1"])
    assert r.exit_code == 0, r.output
    assert "latency" in _text(r)
    assert set(json.loads((new_run / "metrics.json").read_text())["segmenter_iou"]) >= {"test", "test2"}

    # a corrupt image: every other one is written, it is named, and the command exits 1
    copy = tmp_path / "data"
    shutil.copytree(tiny_collection.root, copy)
    bad = tiny_collection.select("test2_bg", ["mug"])[0]
    (copy / bad.image).write_bytes(b"")
    r = runner.invoke(app, ["segment", "run", str(copy), run])
    assert r.exit_code == 1 and f"skipped {bad.frame_id}: {copy / bad.image}: image cannot be read" in _text(r)
    assert "1 image could not be segmented and was skipped" in _text(r)


def test_errors_are_one_sentence(tiny_collection, new_run, tmp_path):
    data = str(tiny_collection.root)
    r = runner.invoke(app, ["segment", "train", data, str(tmp_path / "empty"), "--object", "mug", "--profile", "tiny"])
    assert r.exit_code == 1 and "run `mfpose label train` and `mfpose label run` first" in _text(r)
    assert "Traceback" not in r.output
    r = runner.invoke(app, ["segment", "run", data, str(tmp_path / "empty")])
    assert r.exit_code == 1 and "no Segmenter checkpoint; run `mfpose segment train` first" in _text(r)
    r = runner.invoke(
        app,
        [
            "segment",
            "train",
            data,
            str(new_run),
            "--model",
            "faithful",
            "--profile",
            "tiny",
            "--weights",
            str(tmp_path / "missing.pth"),
            "--object",
            "mug",
        ],
    )
    assert r.exit_code == 1 and "missing.pth: weights file does not exist" in _text(r)


def test_segment_run_never_writes_outside_the_run(tiny_collection, trained_run, tmp_path):
    """A frames.csv naming an image by absolute path: `segment run` once overwrote that file (issue 17)."""
    import csv

    victim = tmp_path / "victim.jpg"
    shutil.copyfile(tiny_collection.image_path(tiny_collection.select("test", ["mug"])[0]), victim)
    before = victim.read_bytes()
    data, run = tmp_path / "data", tmp_path / "run"
    shutil.copytree(tiny_collection.root, data)
    shutil.copytree(trained_run, run)
    with open(data / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    row = next(r for r in rows if r["split"] == "test" and r["object"] == "mug")
    row["image"] = str(victim)
    with open(data / "frames.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    outside = sorted(p for p in tmp_path.rglob("*") if not p.is_relative_to(run))
    r = runner.invoke(app, ["segment", "run", str(data), str(run), "--splits", "test"])
    assert r.exit_code == 1 and f"column image {str(victim)!r} is absolute" in _text(r) and "Traceback" not in r.output
    assert victim.read_bytes() == before
    assert sorted(p for p in tmp_path.rglob("*") if not p.is_relative_to(run)) == outside
