"""Paths a dataset names stay inside it; per-frame outputs stay inside their run (issue 17)."""

import csv
import shutil

import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset, DatasetError
from mfpose.data.paths import frame_output, inside
from mfpose.data.validate import validate_dataset
from mfpose.labeler import cam_mask_path, mask_path
from mfpose.segmenter.predict import segmented_path

runner = CliRunner()
HOSTILE = {  # name: the image cell, given the victim's absolute path; None: a symbolic link out
    "absolute": lambda victim: str(victim),
    "dotdot": lambda victim: f"../{victim.name}",
    "inner-dotdot": lambda victim: f"images/../../{victim.name}",
    "backslash-dotdot": lambda victim: f"..\\{victim.name}",
    "symlink-out": None,
    "empty": lambda victim: "",
    "control-character": lambda victim: "images/a\nb.jpg",
    "delete-character": lambda victim: "images/a\x7f.jpg",
}


@pytest.fixture
def hostile(tiny_collection, tmp_path, request):
    """``(dataset copy, frame_id of the edited row, victim file outside it)``: a real dataset without ground
    truth (as an imported one), whose first frame names ``request.param``'s path."""
    victim = tmp_path / "victim.jpg"
    shutil.copyfile(tiny_collection.image_path(tiny_collection.frames[0]), victim)  # a valid image of the right size
    root = tmp_path / "ds"
    shutil.copytree(tiny_collection.root, root, ignore=shutil.ignore_patterns("gt_masks", "truth.csv"))
    with open(root / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    make = HOSTILE[request.param]
    if make is None:
        (root / rows[0]["image"]).unlink()
        (root / rows[0]["image"]).symlink_to(victim)
    else:
        rows[0]["image"] = make(victim)
    with open(root / "frames.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return root, rows[0]["frame_id"], victim


@pytest.mark.parametrize("hostile", list(HOSTILE), indirect=True)
def test_validate_names_a_path_out_of_the_dataset(hostile):
    root, frame_id, _ = hostile
    problems = validate_dataset(root)
    assert len(problems) == 1 and frame_id in problems[0], problems
    assert "a dataset names files inside its folder" in problems[0]
    r = runner.invoke(app, ["data", "validate", str(root)])
    assert r.exit_code == 1 and "Traceback" not in r.output


@pytest.mark.parametrize("hostile", list(HOSTILE), indirect=True)
def test_reading_refuses_a_path_out_of_the_dataset(hostile):
    root, frame_id, _ = hostile
    with pytest.raises(DatasetError, match=frame_id):
        ds = Dataset.load(root)  # the row's text is refused here
        ds.image_path(ds.frames[0])  # a symbolic link out, here


@pytest.mark.parametrize("hostile", [h for h in HOSTILE if HOSTILE[h] is not None], indirect=True)
def test_writers_refuse_a_frame_naming_a_path_out_of_the_run(hostile, tiny_collection, tmp_path):
    root, frame_id, victim = hostile
    with open(root / "frames.csv", newline="") as fh:
        image = next(csv.DictReader(fh))["image"]
    frame = tiny_collection.frames[0].__class__(**{**vars(tiny_collection.frames[0]), "image": image})
    run = tmp_path / "run"
    for where in (mask_path, cam_mask_path, segmented_path):
        with pytest.raises(DatasetError, match=frame_id):
            where(run, frame)
    assert victim.read_bytes() == tiny_collection.image_path(tiny_collection.frames[0]).read_bytes()


def test_a_run_folder_linked_out_is_refused(tiny_collection, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    run = tmp_path / "run"
    run.mkdir()
    (run / "masks").symlink_to(outside, target_is_directory=True)
    with pytest.raises(DatasetError, match="not to a file inside"):
        mask_path(run, tiny_collection.frames[0])
    assert frame_output(run, "segmented", tiny_collection.frames[0]).is_relative_to(run)
    with pytest.raises(DatasetError, match="not to a file inside"):
        inside(run, ".", "here")
