import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.evaluation.report import ReportError, write_report
from mfpose.io import write_image, write_json

CHROMIUM = Path("/usr/bin/chromium")
runner = CliRunner()


def picture(path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    write_image(
        path, cv2.resize(rng.integers(0, 255, (8, 12, 3), dtype=np.uint8), (240, 160), interpolation=cv2.INTER_NEAREST)
    )


@pytest.fixture
def grid(tmp_path, grid_rows):
    """A finished grid's OUT folder: experiments.json, a shared group with figures, runs with error plots."""
    out = tmp_path / "grid"
    write_json(
        out / "experiments.json",
        {
            "grid": "thesis28",
            "data": "sim",
            "config": {"profile": "tiny"},
            "done": 28,
            "total": 28,
            "experiments": grid_rows,
        },
    )
    write_json(
        out / "shared" / "sol-mug" / "metrics.json",
        {"labeler_iou": 0.61, "cam_iou": 0.4, "segmenter_iou": {"test": 0.7, "test2": 0.5}},
    )
    picture(out / "shared" / "sol-mug" / "figures" / "labeler_mug-r1-00003.png", 1)
    picture(out / "shared" / "sol-mug" / "segmenter" / "overlays" / "test2" / "mug-r3-00001.png", 2)
    for k, row in enumerate(grid_rows[:3]):
        picture(out / row["run"] / "regressor" / "plots" / "error_histograms.png", 3 + k)
    write_json(
        out / "shared" / "sol-mug" / "stages" / "label.json", {"stage": "label", "done": True, "seconds": 1800.0}
    )
    write_json(
        out / "shared" / "sol-mug" / "stages" / "segment.json", {"stage": "segment", "done": False, "config": {}}
    )
    for k, row in enumerate(grid_rows[:2]):
        write_json(
            out / row["run"] / "stages" / "regress.json", {"stage": "regress", "done": True, "seconds": 300.0 * (k + 1)}
        )
    return out


def screenshot(page: Path, tmp_path: Path) -> np.ndarray:
    shot = tmp_path / "shot.png"
    cmd = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'profile'}",
        f"--screenshot={shot}",
        "--window-size=1200,2000",
        page.resolve().as_uri(),
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)
    return cv2.imread(str(shot))


def test_grid_report_has_every_table_and_inlines_every_image(grid):
    r = write_report(grid)
    assert r["kind"] == "grid"
    page = r["html"].read_text()
    for key in ("all", "baseline", "segmented", "mse+mse", "mse+quatdif", "test2", "groups"):
        assert f'id="table-{key}"' in page
    assert page.count("<img") == 5 and page.count('src="data:image/png;base64,') == 5  # self-contained
    assert "Segmented beats Baseline on 28 of 28 test2 metrics (100.0 %)" in page
    md = r["markdown"].read_text()
    assert md.count("**Mean results") == 6 and "](shared/sol-mug/figures/labeler_mug-r1-00003.png)" in md


@pytest.mark.skipif(not CHROMIUM.is_file(), reason="needs headless Chromium (apt-get install chromium)")
def test_html_report_renders_in_headless_chromium(grid, tmp_path):
    shot = screenshot(write_report(grid)["html"], tmp_path)
    assert shot is not None and shot.shape[:2] == (2000, 1200)
    assert shot.std() > 20  # not a blank page
    green, red = (shot[..., 1] > 100) & (shot[..., 2] < 60), (shot[..., 2] > 160) & (shot[..., 1] < 60)
    assert green.sum() > 50 and red.sum() > 50  # best and worst cells are coloured


def test_run_report_shows_the_mean_pose_baseline(tmp_path):
    run = tmp_path / "run"
    split = {
        "n": 12,
        "position_cm_mean": 3.5,
        "position_cm_median": 3.0,
        "orientation_deg_mean": 11.0,
        "orientation_deg_median": 9.0,
        "acc_5cm_5deg": 0.2,
        "acc_10cm_10deg": 0.6,
    }
    base = {**split, "position_cm_mean": 17.25, "orientation_deg_mean": 36.5}
    write_json(
        run / "metrics.json",
        {
            "splits": {"test": split, "test2": split},
            "mean_pose_baseline": {"test": base, "test2": base},
            "labeler_iou": 0.5,
            "segmenter_iou": {"test": 0.75},
            "experiment": {"setting": "sol", "object": "mug", "input": "segmented", "loss": "mse+mse"},
        },
    )
    picture(run / "regressor" / "plots" / "error_histograms.png", 0)
    r = runner.invoke(app, ["report", str(run)])
    assert r.exit_code == 0, r.output
    page = (run / "report.html").read_text()
    assert 'id="table-run"' in page and "17.25" in page and "36.50" in page and "segmenter_iou test 0.750" in page
    assert "mfpose run: sol mug segmented mse+mse" in page and page.count("data:image/png;base64,") == 1
    r = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert r.exit_code == 1 and "neither experiments.json" in r.output
    with pytest.raises(ReportError):
        write_report(tmp_path)


def test_run_report_shows_the_object_model(tmp_path):
    run = tmp_path / "run"
    write_json(
        run / "metrics.json",
        {"splits": {}, "model": {"evaluation": {"model_to_mesh_mm": 3.25, "mesh_to_model_mm": 4.5, "voxel_iou": 0.8}}},
    )
    picture(run / "model" / "turntable.png", 1)
    r = runner.invoke(app, ["report", str(run)])
    assert r.exit_code == 0, r.output
    page = (run / "report.html").read_text()
    assert (
        "model to mesh 3.25 mm" in page
        and "object model: turntable" in page
        and page.count("data:image/png;base64,") == 1
    )


def test_grid_report_sums_the_wall_time_of_finished_stages(grid):
    md = write_report(grid)["markdown"].read_text()
    # label 1800 s once, regress 300 + 600 s; the unfinished segment stage is not counted
    assert "| label | 1 | 1800 | 0.50 |\n| regress | 2 | 450 | 0.25 |\n| *all stages* | 3 | 900 | 0.75 |" in md
    assert "| segment |" not in md


def test_run_report_of_a_refined_run_shows_both_poses_the_lost_flags_and_the_outlines(tmp_path):
    run = tmp_path / "run"
    refined = {"n": 12, "position_cm_mean": 1.25, "orientation_deg_mean": 4.75}
    own = {"n": 12, "position_cm_mean": 4.5, "orientation_deg_mean": 33.5}
    write_json(
        run / "metrics.json",
        {
            "splits": {"test2": refined},
            "regressor_splits": {"test2": own},
            "refine": {"lost": {"test2": {"object_frames": 0.01, "noclass_frames": 0.98, "noclass_n": 215}}},
        },
    )
    picture(run / "refine" / "overlays" / "test2_mug-r3-00001.jpg", 2)
    r = runner.invoke(app, ["report", str(run)])
    assert r.exit_code == 0, r.output
    page = (run / "report.html").read_text()
    assert "Pose errors, refined" in page and "Pose errors of the Regressor alone" in page
    assert "1.25" in page and "33.50" in page and "98.0% of 215 noclass frames" in page
    assert "refined outline: test2_mug-r3-00001" in page and page.count("data:image/jpeg;base64,") == 1
