"""The object model: a carved box is the box, a moving gripper is voted away, files round-trip."""

import numpy as np
import pytest

from mfpose.config import ModelConfig
from mfpose.geometry import quat_to_matrix
from mfpose.model import ModelError, ObjectModel, View
from mfpose.model.figure import look_at

HALF = np.array([0.03, 0.02, 0.015])  # a 6 x 4 x 3 cm box at the object's origin
FACE_COLOURS = np.array([[220, 30, 30], [30, 200, 30], [30, 30, 220], [220, 220, 30], [30, 220, 220], [220, 30, 220]])
K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
SIZE = (120, 160)


def _render_boxes(pose: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast axis-aligned boxes ``(centre, half)`` seen at ``pose``: ``(mask, image)``; box 0's faces
    in FACE_COLOURS (order -x, +x, -y, +y, -z, +z), the others grey."""
    R, t = quat_to_matrix(pose[3:]), pose[:3]
    v, u = np.mgrid[: SIZE[0], : SIZE[1]] + 0.5
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    origin, dirs = -R.T @ t, rays @ R  # in the object's frame
    best = np.full(len(rays), np.inf)
    colour = np.zeros((len(rays), 3), np.uint8)
    for b, (centre, half) in enumerate(boxes):
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (centre - half - origin) / dirs, (centre + half - origin) / dirs
        near, far = np.minimum(t0, t1), np.maximum(t0, t1)
        enter, leave = near.max(1), far.min(1)
        hit = (enter <= leave) & (enter > 0) & (enter < best)
        axis = near.argmax(1)
        side = (dirs[np.arange(len(dirs)), axis] < 0).astype(int)  # entering through the + face
        best[hit] = enter[hit]
        colour[hit] = FACE_COLOURS[2 * axis[hit] + side[hit]] if b == 0 else 128
    return np.isfinite(best).reshape(SIZE), colour.reshape(*SIZE, 3)


def _views(n: int, gripper: bool = False) -> list[View]:
    rng = np.random.default_rng(0)
    views = []
    for i in range(n):
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.9, 0.9)
        eye = 0.4 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        pose = look_at(eye)
        boxes = [(np.zeros(3), HALF)]
        if gripper:  # a finger on the +x end in one grasp, on the -x end in the other
            boxes.append((np.array([0.04 if i % 2 else -0.04, 0, 0]), np.array([0.01, 0.01, 0.01])))
        mask, image = _render_boxes(pose, boxes)
        views.append(View(K, pose, mask, image))
    return views


def _cfg(**kw) -> ModelConfig:
    return ModelConfig.for_profile("tiny", **{"voxel_mm": 2.0, "search_half_extent_m": 0.08, **kw})


def test_a_carved_box_matches_the_box():
    model = ObjectModel.build(_views(40), _cfg())
    extent = np.array(model.card["extent_m"])
    assert np.all(np.abs(extent - 2 * HALF) < 0.008), extent  # the hull of 40 views is a little larger at the corners
    inside = np.abs(model.vertices) - HALF  # distance of each vertex to the box's surface
    to_surface = np.where(inside.max(1) > 0, np.linalg.norm(np.maximum(inside, 0), axis=1), -inside.max(1))
    assert np.mean(to_surface) < 0.002, np.mean(to_surface)
    x, y, z = model.vertices.T
    top = (z > HALF[2] - 0.001) & (np.abs(x) < 0.02) & (np.abs(y) < 0.012)  # inside the +z face: magenta
    front = (x > HALF[0] - 0.001) & (np.abs(y) < 0.012) & (np.abs(z) < 0.008)  # inside the +x face: green
    assert np.median(model.colours[top], 0).astype(int).tolist() == FACE_COLOURS[5].tolist()
    assert np.median(model.colours[front], 0).astype(int).tolist() == FACE_COLOURS[1].tolist()
    outward = np.einsum("ij,ij->i", model.normals[top], np.array([[0, 0, 1.0]]))
    assert np.median(outward) > 0.9  # normals point out of the object


def test_voting_carves_away_a_gripper_that_moves_between_grasps():
    views = _views(40, gripper=True)
    voted, clean = ObjectModel.build(views, _cfg()), ObjectModel.build(_views(40), _cfg())
    assert voted.card["extent_m"][0] < clean.card["extent_m"][0] + 0.008  # the 2 cm fingers are gone, but a rim
    everything = ObjectModel.build(views, _cfg(vote=0.45))
    assert everything.card["extent_m"][0] > 2 * HALF[0] + 0.02  # a loose vote keeps both fingers


def test_a_few_bad_masks_do_not_cut_the_object():
    views = _views(40)
    for view in views[:2]:  # two masks lose half of the object
        view.mask[:, : SIZE[1] // 2] = False
    model = ObjectModel.build(views, _cfg())
    assert np.all(np.abs(np.array(model.card["extent_m"]) - 2 * HALF) < 0.008)
    with pytest.raises(AssertionError):  # where intersecting the masks loses it
        intersected = ObjectModel.build(views, _cfg(vote=1.0))
        assert np.all(np.abs(np.array(intersected.card["extent_m"]) - 2 * HALF) < 0.008)


def test_save_and_load_round_trip(tmp_path):
    model = ObjectModel.build(_views(20), _cfg(voxel_mm=4.0))
    model.save(tmp_path / "m")
    back = ObjectModel.load(tmp_path / "m")
    assert np.allclose(back.vertices, model.vertices, atol=1e-6) and np.array_equal(back.faces, model.faces)
    assert np.array_equal(back.colours, model.colours) and back.card["views"] == 20


@pytest.mark.parametrize("content", [b"", b"ply\nformat ascii 1.0\nelement vertex 3\n", b"\x00\xff" * 100])
def test_a_model_file_that_is_not_one_is_named(tmp_path, content):
    model = ObjectModel.build(_views(20), _cfg(voxel_mm=4.0))
    model.save(tmp_path / "m")
    (tmp_path / "m" / "mesh.ply").write_bytes(content)
    with pytest.raises(ModelError, match="mesh.ply: not"):
        ObjectModel.load(tmp_path / "m")
    with pytest.raises(ModelError, match="no object model here"):
        ObjectModel.load(tmp_path / "nothing")


def test_no_agreeing_masks_is_one_sentence():
    views = _views(10)
    for view in views:
        view.mask[:] = False
    with pytest.raises(ModelError, match="masks"):
        ObjectModel.build(views, _cfg())
