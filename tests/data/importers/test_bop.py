"""The BOP importer on 40 real LM-O frames (shared/data/lmo-sample, scene test/000002, objects 8 and 9)."""

import csv
import json
import re
import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset
from mfpose.data.ground_truth import gt_mask_path
from mfpose.data.importers import ImporterError
from mfpose.data.importers.bop import import_bop, load_model_points, read_ply
from mfpose.data.validate import validate_dataset
from mfpose.geometry import project_points, quat_to_matrix

SAMPLE = Path(__file__).resolve().parents[4] / "shared" / "data" / "lmo-sample"
if not SAMPLE.is_dir():
    SAMPLE = Path("/work/shared/data/lmo-sample")
SCENE = SAMPLE / "test" / "000002"
MODELS = SAMPLE / "models"
pytestmark = pytest.mark.skipif(not SCENE.is_dir(), reason="shared/data/lmo-sample is not here")


@pytest.fixture(scope="module")
def driller(tmp_path_factory):
    out = tmp_path_factory.mktemp("bop") / "lmo8"
    summary = import_bop(SCENE, out, 8, models=MODELS)
    return out, summary


def _json(name):
    return json.loads((SCENE / name).read_text())


def _entry(doc, frame_id, gt_index):
    return doc[str(int(frame_id.split("_")[1]))][gt_index]


def _gt_index(frame_id, obj_id=8):
    return [g["obj_id"] for g in _entry(_json("scene_gt.json"), frame_id, slice(None))].index(obj_id)


def test_import_validates_and_keeps_every_frame(driller):
    out, summary = driller
    assert validate_dataset(out) == []
    ds = Dataset.load(out)
    assert len(ds.frames) == 40 and summary["frames"] == 40
    assert ds.classes == ["noclass", "obj_000008"]
    assert {f.split for f in ds.frames} == {"train", "val", "test"}
    assert [len(ds.select(s)) for s in ("train", "val", "test")] == [30, 4, 6]
    cam = _json("scene_camera.json")
    np.testing.assert_allclose(ds.K, np.reshape(cam["3"]["cam_K"], (3, 3)))
    np.testing.assert_allclose(ds.camera_to_robot, [0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(ds.origin_pose("obj_000008"), [0, 0, 0, 0, 0, 0, 1])
    # No gripper: E repeats the label and D is the identity.
    for f in ds.frames:
        np.testing.assert_array_equal(f.ee_pose, f.pose)
    assert all(r.D == [0, 0, 0, 0, 0, 0, 1] for r in ds.rounds)


def test_labels_are_the_bop_pose_in_metres(driller):
    ds = Dataset.load(driller[0])
    gt = _json("scene_gt.json")
    for f in ds.frames:
        g = _entry(gt, f.frame_id, _gt_index(f.frame_id))
        np.testing.assert_allclose(f.pose[:3], np.array(g["cam_t_m2c"]) / 1000.0, atol=1e-9)
        # LM-O's rotations carry a scale of up to 0.25 %: the label is the nearest rotation.
        np.testing.assert_allclose(quat_to_matrix(f.pose[3:]), np.reshape(g["cam_R_m2c"], (3, 3)), atol=6e-3)


def test_projected_model_centre_lies_in_the_visible_box(driller):
    ds = Dataset.load(driller[0])
    info = _json("scene_gt_info.json")
    for f in ds.frames:
        u, v = project_points(f.pose[:3], ds.K)
        x, y, w, h = _entry(info, f.frame_id, _gt_index(f.frame_id))["bbox_visib"]
        assert x <= u <= x + w and y <= v <= y + h, f.frame_id


def test_rendered_silhouettes_match_the_bop_object_boxes(driller):
    out, summary = driller
    ds = Dataset.load(out)
    info = _json("scene_gt_info.json")
    assert summary["gt_masks"].startswith("silhouette")
    ious = []
    for f in ds.frames:
        mask = cv2.imread(str(gt_mask_path(out, f)), cv2.IMREAD_GRAYSCALE)
        assert set(np.unique(mask)) <= {0, 255}
        ys, xs = np.nonzero(mask)
        a = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        x, y, w, h = _entry(info, f.frame_id, _gt_index(f.frame_id))["bbox_obj"]
        b = (x, y, x + w, y + h)
        inter = max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))
        ious.append(inter / ((a[2] - a[0]) * (a[3] - a[1]) + w * h - inter))
    assert min(ious) > 0.8 and np.mean(ious) > 0.93


def test_models_give_diameter_and_points_in_metres(driller):
    out, _ = driller
    obj = json.loads((out / "dataset.json").read_text())["objects"]["obj_000008"]
    assert obj["diameter"] == pytest.approx(0.261472)
    pts = load_model_points(out, "obj_000008")
    assert pts.shape == (2000, 3)
    assert 0.2 < np.ptp(pts[:, 0]) < 0.24  # size_x 229.5 mm
    assert (out / obj["model"]).is_file()


def test_min_visible_drops_occluded_frames(tmp_path):
    info, gt = _json("scene_gt_info.json"), _json("scene_gt.json")
    expected = sum(
        info[k][[g["obj_id"] for g in gt[k]].index(9)]["visib_fract"] >= 0.8
        for k in gt
        if 9 in [g["obj_id"] for g in gt[k]]
    )
    s = import_bop(SCENE, tmp_path / "duck", 9, min_visible=0.8)
    assert s["frames"] == expected < 40
    assert s["skipped"]["000002"]["without_object"] == 40 - sum(9 in [g["obj_id"] for g in v] for v in gt.values())
    assert validate_dataset(tmp_path / "duck") == []


def _copy_scene(tmp_path):
    scene = tmp_path / "scene" / "000002"
    shutil.copytree(SCENE, scene)
    return scene


def test_non_orthonormal_rotation_is_reported_by_frame(tmp_path):
    scene = _copy_scene(tmp_path)
    gt = json.loads((scene / "scene_gt.json").read_text())
    for k in ("61", "417"):
        g = next(g for g in gt[k] if g["obj_id"] == 8)
        g["cam_R_m2c"] = list(np.array(g["cam_R_m2c"]) * 1.05)
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(ImporterError, match=r"scene_gt\.json: cam_R_m2c of object 8 is not a rotation.* 61 .*417") as e:
        import_bop(scene, tmp_path / "out", 8)
    # only the two corrupted frames are named (the message's path may hold any digits)
    assert re.search(r"in images 61 \(off by [\d.]+\), 417 \(off by [\d.]+\)$", str(e.value))
    assert not (tmp_path / "out").exists()  # nothing written


def test_bad_inputs_are_one_clear_sentence(tmp_path):
    with pytest.raises(ImporterError, match="object 3 is in no scene_gt.json here; its objects are 1, 5, 6, 8, 9"):
        import_bop(SCENE, tmp_path / "a", 3)
    with pytest.raises(ImporterError, match="split-by scene needs at least 2 scene folders"):
        import_bop(SCENE, tmp_path / "b", 8, split_by="scene")
    scene = _copy_scene(tmp_path)
    cam = json.loads((scene / "scene_camera.json").read_text())
    cam["102"]["cam_K"][0] = 600.0
    (scene / "scene_camera.json").write_text(json.dumps(cam))
    with pytest.raises(ImporterError, match="cam_K of image 102 differs"):
        import_bop(scene, tmp_path / "c", 8)
    (scene / "rgb" / "000038.png").unlink()
    with pytest.raises(ImporterError, match="no image 000038"):
        import_bop(scene, tmp_path / "d", 9)


def test_scene_split_over_a_folder_of_scenes(tmp_path):
    root = tmp_path / "test"
    for name in ("000002", "000003"):
        shutil.copytree(SCENE, root / name)
    s = import_bop(root, tmp_path / "out", 9, split_by="scene")
    ds = Dataset.load(tmp_path / "out")
    assert validate_dataset(tmp_path / "out") == []
    single = import_bop(SCENE, tmp_path / "one", 9)["frames"]
    assert len(ds.rounds) == 2 and s["frames"] == 2 * single
    assert len({f.frame_id for f in ds.frames}) == len(ds.frames)
    for r in ds.rounds:
        assert len({f.split for f in ds.frames if f.round == r.round}) == 1  # whole scenes per split


def _ply_bytes(fmt):
    verts = [
        (0.0, 0.0, 0.0, 0.1),
        (1.0, 0.0, 0.0, 0.2),
        (1.0, 1.0, 0.0, 0.3),
        (0.0, 1.0, 0.0, 0.4),
        (0.5, 0.5, 1.0, 0.5),
    ]
    faces = [(0, 1, 2, 3), (0, 1, 4), (1, 2, 4)]
    head = (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex 5\nproperty float x\nproperty float y\n"
        "property float z\nproperty float confidence\nelement face 3\nproperty list uchar int vertex_indices\n"
        "property uchar flags\nend_header\n"
    )
    if fmt == "ascii":
        body = "".join(" ".join(map(str, v)) + "\n" for v in verts)
        body += "".join(f"{len(f)} {' '.join(map(str, f))} 7\n" for f in faces)
        return (head + body).encode()
    e = "<" if fmt == "binary_little_endian" else ">"
    body = b"".join(struct.pack(e + "4f", *v) for v in verts)
    body += b"".join(struct.pack(e + "B" + "i" * len(f) + "B", len(f), *f, 7) for f in faces)
    return head.encode() + body


def test_ply_reader_agrees_across_formats(tmp_path):
    results = []
    for fmt in ("ascii", "binary_little_endian", "binary_big_endian"):
        p = tmp_path / f"{fmt}.ply"
        p.write_bytes(_ply_bytes(fmt))
        results.append(read_ply(p))
    for v, f in results:
        np.testing.assert_allclose(v, results[0][0])
        assert sorted(map(tuple, f)) == sorted([(0, 1, 2), (0, 2, 3), (0, 1, 4), (1, 2, 4)])
    v, f = read_ply(MODELS / "obj_000008.ply")
    assert v.shape == (10215, 3) and f.shape == (20426, 3) and f.max() < len(v)
    (tmp_path / "bad.ply").write_bytes(b"not a mesh")
    with pytest.raises(ImporterError, match="not a PLY file"):
        read_ply(tmp_path / "bad.ply")


def test_cli_import_bop(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["import", "bop", str(SCENE), str(tmp_path / "duck"), "--object", "9"])
    assert res.exit_code == 0, res.output
    assert "frames of obj_000009" in " ".join(res.output.split())
    assert validate_dataset(tmp_path / "duck") == []
    with (tmp_path / "duck" / "bop_gt_info.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == len(Dataset.load(tmp_path / "duck").frames)
    res = runner.invoke(app, ["import", "bop", str(SCENE), str(tmp_path / "duck"), "--object", "9"])
    assert res.exit_code != 0 and "is not an empty folder" in " ".join(res.output.split())


def test_slightly_scaled_real_rotations_are_named_and_projected(driller):
    """LM-O's own matrices are up to 0.24 % off orthonormal: imported, but named by image."""
    out, summary = driller
    fixed = summary["skipped"]["000002"]["reorthonormalised"]
    assert 3 in fixed and len(fixed) == len(set(fixed)) > 0
    from mfpose.geometry import quat_to_matrix

    ds = Dataset.load(out)
    R = quat_to_matrix(ds.poses(ds.frames)[:, 3:])
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
