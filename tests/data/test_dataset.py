import csv
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset, DatasetError
from mfpose.data.validate import validate_dataset

runner = CliRunner()


@pytest.fixture
def copy(tiny_collection, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(tiny_collection.root, dst)
    return dst


def edit_frames(root, line, column, value):
    """Set one cell of frames.csv (``line`` counts the header as line 1)."""
    with open(root / "frames.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    rows[line - 2][column] = value
    with open(root / "frames.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return rows[line - 2]


def first_object_line(root):
    with open(root / "frames.csv", newline="") as fh:
        for i, row in enumerate(csv.DictReader(fh), start=2):
            if row["object"] != "noclass":
                return i, row


def test_tiny_collection_is_valid(tiny_collection):
    assert validate_dataset(tiny_collection.root) == []
    result = runner.invoke(app, ["data", "validate", str(tiny_collection.root)])
    assert result.exit_code == 0, result.output
    assert "valid" in result.output


def test_load_round_trips_the_manifest(tiny_collection):
    ds = Dataset.load(tiny_collection.root)
    assert [f.frame_id for f in ds.frames] == [f.frame_id for f in tiny_collection.frames]
    assert np.allclose(
        ds.poses(ds.select("train", ["mug"])), tiny_collection.poses(tiny_collection.select("train", ["mug"]))
    )
    assert ds.classes == ["noclass", "mug", "remote"]
    assert all(f.pose is None for f in ds.select(objects=["noclass"]))


def problems_of(root):
    result = runner.invoke(app, ["data", "validate", str(root)])
    assert result.exit_code != 0
    return result.output


def test_corrupt_image_is_named(copy):
    line, row = first_object_line(copy)
    data = (copy / row["image"]).read_bytes()
    (copy / row["image"]).write_bytes(data[: len(data) // 2])  # truncated JPEG
    out = problems_of(copy)
    assert row["image"] in out and "cannot be read" in out and row["frame_id"] in out


def test_garbage_image_is_named(copy):
    _, row = first_object_line(copy)
    (copy / row["image"]).write_bytes(b"not an image at all")
    assert "cannot be read" in problems_of(copy)


def test_missing_image_is_named(copy):
    _, row = first_object_line(copy)
    (copy / row["image"]).unlink()
    out = problems_of(copy)
    assert row["image"] in out and "missing" in out


def test_non_unit_quaternion_is_named_with_file_and_line(copy):
    line, row = first_object_line(copy)
    edit_frames(copy, line, "qw", str(float(row["qw"]) + 0.5))
    out = problems_of(copy)
    assert f"frames.csv line {line}" in out and "norm" in out and row["frame_id"] in out


def test_nan_is_named(copy):
    line, _ = first_object_line(copy)
    edit_frames(copy, line, "ee_y", "nan")
    out = problems_of(copy)
    assert f"frames.csv line {line}" in out and "ee_y is nan" in out


def test_duplicate_id_and_split_leak_are_found(copy):
    line, row = first_object_line(copy)
    edit_frames(copy, line + 1, "frame_id", row["frame_id"])
    edit_frames(copy, line, "split", "test2")  # a training round's frame put in test2
    problems = validate_dataset(copy)
    assert any("appears 2 times" in p for p in problems)
    assert any("leaks across splits" in p for p in problems)
    assert any("environment ['wall'] appears in training splits and in test2" in p for p in problems)


def test_wrong_image_size_is_named(copy):
    import cv2

    _, row = first_object_line(copy)
    cv2.imwrite(str(copy / row["image"]), np.zeros((10, 10, 3), np.uint8))
    assert "is 10x10, the dataset says 48x85" in problems_of(copy)


def test_missing_mask_and_unknown_class(copy):
    line, row = first_object_line(copy)
    next((copy / "gt_masks").rglob("*.png")).unlink()
    edit_frames(copy, line, "object", "teapot")
    problems = validate_dataset(copy)
    assert any("ground-truth mask is missing" in p for p in problems)
    assert any("'teapot' is not one of the classes" in p for p in problems)


def test_load_refuses_a_broken_manifest_with_one_sentence(copy):
    (copy / "dataset.json").write_text("{ not json")
    with pytest.raises(DatasetError, match="dataset.json: not valid JSON"):
        Dataset.load(copy)
    assert validate_dataset(copy / "nowhere") == [f"{copy / 'nowhere'}: no such dataset folder"]


def test_contact_sheet_draws_axes(tiny_collection, tmp_path):
    import cv2

    out = tmp_path / "sheet.png"
    result = runner.invoke(
        app, ["data", "show", str(tiny_collection.root), "--out", str(out), "--n", "8", "--columns", "4"]
    )
    assert result.exit_code == 0, result.output
    sheet = cv2.imread(str(out))[..., ::-1]
    assert sheet.shape[0] > 48 and sheet.shape[1] == 4 * 214
    red = (sheet[..., 0] > 200) & (sheet[..., 1] < 80) & (sheet[..., 2] < 80)
    assert red.sum() > 20  # the x axes (and the red mug)


def test_a_frames_csv_cut_at_a_row_boundary_is_invalid(copy):
    """rounds.json counts each round's frames: a frames.csv that lost its last rows is not a smaller valid dataset."""
    lines = (copy / "frames.csv").read_text().splitlines(keepends=True)
    (copy / "frames.csv").write_text("".join(lines[:-3]))
    problems = validate_dataset(copy, check_images=False)
    last = Dataset.load(copy).frames[-1]
    assert len(problems) == 1 and f"round {last.round} of {last.object!r} has" in problems[0], problems
    assert "rounds.json says" in problems[0]
    assert "rounds.json says" in problems_of(copy)


def test_the_hand_holds_the_object_at_one_place_per_grasp(tiny_collection, copy):
    """``hand_in_object``: the gripper in the object's frame, fixed while the robot holds it (one round), and
    elsewhere after a new grasp; an import without a robot's kinematics has none."""
    ds = Dataset.load(tiny_collection.root)
    by_round = {}
    for f in ds.frames:
        if f.pose is not None:
            by_round.setdefault((f.object, f.round), []).append(ds.hand_in_object(f))
    hands = {key: np.stack(h) for key, h in by_round.items()}
    assert all(np.abs(h - h[0]).max() < 1e-6 for h in hands.values())
    grasp = {(r.object, r.round): r.grasp for r in ds.rounds}
    for (o1, r1), a in hands.items():
        for (o2, r2), b in hands.items():
            if o1 == o2 and r1 < r2:  # a round in a new room repeats a grasp: the same place
                assert (np.linalg.norm(a[0] - b[0]) < 1e-6) == (grasp[o1, r1] == grasp[o2, r2])
    assert len(set(grasp.values())) > 1
    info = dict(ds.info, source="bop")
    imported = Dataset(root=ds.root, info=info, frames=ds.frames, rounds=ds.rounds)
    assert not imported.has_kinematics and imported.hand_in_object(ds.frames[0]) is None


def test_the_robots_hand_is_read_back_and_a_broken_file_is_named(tiny_collection, copy):
    from mfpose.data.dataset import write_hand_points

    ds = Dataset.load(tiny_collection.root)
    hand = ds.hand_points("mug")
    assert hand.shape == (8000, 3) and np.ptp(hand, 0).max() < 0.3  # the Panda's hand and fingers, about 20 cm
    write_hand_points(copy, "mug", hand[:10])
    assert np.allclose(Dataset.load(copy).hand_points("mug"), hand[:10])
    info = dict(ds.info, source="bop")  # an import: its gripper poses are the labels, no hand holds anything
    assert Dataset(root=ds.root, info=info, frames=ds.frames, rounds=ds.rounds).hand_points("mug") is None
    (copy / "hand" / "mug.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(DatasetError, match=r"mug\.ply: not a readable PLY point cloud"):
        Dataset.load(copy).hand_points("mug")
    assert [p for p in validate_dataset(copy) if "mug.ply" in p]
