import csv
import json

import numpy as np
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.tracker import Tracker
from mfpose.tracker.sources import open_source
from mfpose.tracker.track import error_jitter, jitter, summary_path, track

runner = CliRunner()


def test_folder_run_skips_a_bad_frame_and_writes_a_row_per_frame(tiny_run, tiny_collection, tmp_path):
    folder = tmp_path / "frames"
    frames = tiny_collection.select("test", ["mug"])[:3]
    for i, f in enumerate(frames):
        (folder / f"{i:03d}.png").parent.mkdir(exist_ok=True)
        (folder / f"{i:03d}.png").write_bytes(tiny_collection.image_path(f).read_bytes())
    (folder / "001.png").write_bytes(b"truncated")
    reported = []
    s = track(
        Tracker.load(tiny_run, filter="cv"),
        open_source(folder),
        tmp_path / "poses.csv",
        tmp_path / "overlay",
        report=reported.append,
        progress=False,
    )
    assert len(reported) == 1 and "001.png" in reported[0] and s["skipped"][0]["name"] == "001.png"
    rows = list(csv.DictReader((tmp_path / "poses.csv").open()))
    assert [r["name"] for r in rows] == ["000.png", "002.png"] and rows[1]["frame"] == "2"
    assert list(rows[0])[:11] == ["frame", "name", "x", "y", "z", "qx", "qy", "qz", "qw", "confidence", "lost"]
    assert {"preprocess_ms", "regress_ms", "filter_ms", "total_ms"} <= set(rows[0])
    assert json.loads(summary_path(tmp_path / "poses.csv").read_text())["frames"] == 2 and s["fps"] > 0
    assert sorted(p.name for p in (tmp_path / "overlay").iterdir()) == ["000.jpg", "002.jpg"]


def test_cli_tracks_a_split_with_a_video_overlay_and_compares_filtered_with_raw(tiny_run, tiny_collection, tmp_path):
    out = tmp_path / "poses.csv"
    r = runner.invoke(
        app,
        [
            "track",
            str(tiny_run),
            "test2",
            "--data",
            str(tiny_collection.root),
            "--out",
            str(out),
            "--overlay",
            str(tmp_path / "o.mp4"),
            "--filter",
            "slerp",
            "--threads",
            "1",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "noclass frames flagged lost" in r.output and "Accuracy vs the labels" in r.output
    s = json.loads(summary_path(out).read_text())
    n = len(tiny_collection.select("test2", ["mug", "noclass"]))
    assert s["frames"] == n and len(out.read_text().splitlines()) == n + 1 and (tmp_path / "o.mp4").stat().st_size > 0
    assert (
        set(s["accuracy"]) == {"filtered", "raw"}
        and s["jitter"]["filtered"]["jitter_deg"] <= s["jitter"]["raw"]["jitter_deg"]
    )
    bad = runner.invoke(app, ["track", str(tiny_run), str(tmp_path / "nowhere"), "--out", str(out)])
    assert bad.exit_code == 1 and "no such folder, video file, dataset or camera index" in bad.output


def test_jitter_measures_frame_to_frame_change_and_error_jitter_removes_the_motion():
    truth = np.array([[0.01 * k, 0, 0.5, 0, 0, 0, 1.0] for k in range(5)])
    assert np.isclose(jitter(list(truth))["jitter_cm"], 1.0)
    assert np.isclose(
        error_jitter(truth + [0.02, 0, 0, 0, 0, 0, 0], truth)["error_jitter_cm"], 0.0
    )  # a constant offset is no jitter
    noisy = truth.copy()
    noisy[1::2, 0] += 0.01
    assert np.isclose(error_jitter(noisy, truth)["error_jitter_cm"], 1.0)


def test_tracking_a_labeler_folder_says_the_regressor_is_missing(tiny_run, tiny_collection, tmp_path):
    """It said "checkpoint.pt: no checkpoint" (issue 17)."""
    import shutil

    shutil.copytree(tiny_run / "labeler", tmp_path / "lab" / "labeler")
    r = runner.invoke(
        app,
        ["track", str(tmp_path / "lab"), "test", "--data", str(tiny_collection.root), "--out", str(tmp_path / "p.csv")],
    )
    text = " ".join(r.output.split())
    assert (
        r.exit_code == 1 and f"{tmp_path / 'lab'}: no Regressor to track with" in text and "Traceback" not in r.output
    )


def test_the_summary_names_the_filter(tiny_run, tiny_collection, tmp_path):
    """--filter none was summarised as "filter: PoseFilter" (issue 17)."""
    for name in ("none", "slerp"):
        r = runner.invoke(
            app,
            [
                "track",
                str(tiny_run),
                "test",
                "--data",
                str(tiny_collection.root),
                "--out",
                str(tmp_path / "p.csv"),
                "--filter",
                name,
                "--threads",
                "1",
            ],
        )
        assert r.exit_code == 0, r.output
        assert f"filter: {name})" in " ".join(r.output.split())
        assert json.loads(summary_path(tmp_path / "p.csv").read_text())["filter"] == name
