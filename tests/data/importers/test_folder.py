"""The folder importer: images plus a CSV / JSON of label poses."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset, read_image_checked
from mfpose.data.importers import ImporterError
from mfpose.data.importers.folder import import_folder
from mfpose.data.validate import validate_dataset
from mfpose.io import write_image

HEADER = "image,x,y,z,qx,qy,qz,qw"


def _images(root, n=8, size=(12, 16)):
    names = []
    for i in range(n):
        name = f"cam/{i:03d}.png"
        write_image(root / name, np.full(size + (3,), (10 * i, 200, 30), np.uint8))
        names.append(name)
    return names


def _csv(path, rows, header=HEADER):
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def _row(name, i, extra=""):
    return f"{name},{0.01 * i},0.0,0.5,0,0,{np.sin(0.05 * i):.12f},{np.cos(0.05 * i):.12f}{extra}"


def test_import_validates_with_labels_and_images(tmp_path):
    names = _images(tmp_path / "imgs")
    poses = _csv(tmp_path / "poses.csv", [_row(n, i) for i, n in enumerate(names)])
    s = import_folder(tmp_path / "imgs", poses, tmp_path / "out", object_name="cup", seed=3)
    assert validate_dataset(tmp_path / "out") == []
    ds = Dataset.load(tmp_path / "out")
    assert s["frames"] == 8 and ds.classes == ["noclass", "cup"]
    assert [f.frame_id for f in ds.frames] == [n[:-4] for n in names]
    for i, f in enumerate(ds.frames):
        np.testing.assert_allclose(f.pose, [0.01 * i, 0, 0.5, 0, 0, np.sin(0.05 * i), np.cos(0.05 * i)], atol=1e-12)
        np.testing.assert_array_equal(f.ee_pose, f.pose)
    assert sorted({f.split for f in ds.frames}) == ["test", "train", "val"]
    assert read_image_checked(ds.image_path(ds.frames[3]))[0, 0].tolist() == [30, 200, 30]


def test_rounds_splits_and_environments_from_columns(tmp_path):
    names = _images(tmp_path / "imgs")
    rows = [_row(n, i, f",{1 if i < 5 else 2},{'' if i < 5 else 'test2'}") for i, n in enumerate(names)]
    poses = _csv(tmp_path / "poses.csv", rows, HEADER + ",round,split")
    import_folder(tmp_path / "imgs", poses, tmp_path / "out")
    ds = Dataset.load(tmp_path / "out")
    assert validate_dataset(tmp_path / "out") == []
    assert {f.split for f in ds.frames if f.round == 2} == {"test2"}
    assert {f.environment for f in ds.frames if f.round == 2} == {"test2"}
    assert {f.environment for f in ds.frames if f.round == 1} == {"default"}
    assert len(ds.rounds) == 2


def test_json_table(tmp_path):
    names = _images(tmp_path / "imgs", n=3)
    doc = [{"image": n, "x": 0, "y": 0, "z": 1, "qx": 0, "qy": 0, "qz": 0, "qw": 1} for n in names]
    (tmp_path / "poses.json").write_text(json.dumps(doc))
    assert import_folder(tmp_path / "imgs", tmp_path / "poses.json", tmp_path / "out")["frames"] == 3
    assert validate_dataset(tmp_path / "out") == []


@pytest.mark.parametrize(
    "rows, header, message",
    [
        (["cam/000.png,0,0,0,0,0,0"], "image,x,y,z,qx,qy,qz", "missing column qw"),
        (["cam/000.png,0,0,0,0,0,0,1", "cam/001.png,0,0,0,0,0,0,2"], HEADER, "line 3: quaternion .* norm 2.0000"),
        (["cam/000.png,0,nan,0,0,0,0,1"], HEADER, "line 2: column y is nan"),
        (["cam/000.png,0,a,0,0,0,0,1"], HEADER, "line 2: column y is 'a', not a number"),
        (["cam/009.png,0,0,0,0,0,0,1"], HEADER, "009.png: image file is missing"),
        (["../x.png,0,0,0,0,0,0,1"], HEADER, "must be a path relative to"),
        (["cam/000.png,0,0,0,0,0,0,1", "cam/000.png,0,0,0,0,0,0,1"], HEADER, "listed twice"),
        (
            ["cam/000.png,0,0,0,0,0,0,1,1,test2", "cam/001.png,0,0,0,0,0,0,1,1,train"],
            HEADER + ",round,split",
            "round 1 mixes training splits",
        ),
        (["cam/000.png,0,0,0,0,0,0,1,1,nope"], HEADER + ",round,split", "split 'nope' is not one of"),
        ([], HEADER, "no rows"),
    ],
)
def test_bad_tables_fail_with_one_sentence(tmp_path, rows, header, message):
    _images(tmp_path / "imgs", n=2)
    poses = _csv(tmp_path / "poses.csv", rows, header)
    with pytest.raises(ImporterError, match=message):
        import_folder(tmp_path / "imgs", poses, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_images_of_different_sizes_fail(tmp_path):
    _images(tmp_path / "imgs", n=2)
    write_image(tmp_path / "imgs" / "cam" / "001.png", np.zeros((5, 5, 3), np.uint8))
    poses = _csv(tmp_path / "poses.csv", [_row("cam/000.png", 0), _row("cam/001.png", 1)])
    with pytest.raises(ImporterError, match="001.png: image is 5x5 but .*000.png is 12x16"):
        import_folder(tmp_path / "imgs", poses, tmp_path / "out")


def test_cli_import_folder(tmp_path):
    names = _images(tmp_path / "imgs", n=4)
    poses = _csv(tmp_path / "poses.csv", [_row(n, i) for i, n in enumerate(names)])
    runner = CliRunner()
    res = runner.invoke(
        app, ["import", "folder", str(tmp_path / "imgs"), str(poses), str(tmp_path / "out"), "--object", "box"]
    )
    assert res.exit_code == 0, res.output
    assert "wrote 4 frames of box" in " ".join(res.output.split())
    res = runner.invoke(
        app, ["import", "folder", str(tmp_path / "imgs"), str(tmp_path / "nope.csv"), str(tmp_path / "o2")]
    )
    assert res.exit_code == 1 and "nope.csv: pose table is missing" in " ".join(res.output.split())
