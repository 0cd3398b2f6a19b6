"""The object model: a carved box is the box, a moving gripper is voted away, a hand that hides part of it in one
grasp does not dent it, files round-trip."""

import numpy as np
import pytest

from mfpose.config import ModelConfig
from mfpose.model import ModelError, ObjectModel, View
from mfpose.model.carve import carve
from mfpose.model.figure import look_at


def _cfg(**kw) -> ModelConfig:
    return ModelConfig.for_profile("tiny", **{"voxel_mm": 2.0, "search_half_extent_m": 0.08, **kw})


def test_a_carved_box_matches_the_box(box):
    model = ObjectModel.build(box.views(40), _cfg())
    extent = np.array(model.card["extent_m"])
    assert np.all(np.abs(extent - 2 * box.HALF) < 0.008), (
        extent
    )  # the hull of 40 views is a little larger at the corners
    inside = np.abs(model.vertices) - box.HALF  # distance of each vertex to the box's surface
    to_surface = np.where(inside.max(1) > 0, np.linalg.norm(np.maximum(inside, 0), axis=1), -inside.max(1))
    assert np.mean(to_surface) < 0.002, np.mean(to_surface)
    x, y, z = model.vertices.T
    top = (z > box.HALF[2] - 0.001) & (np.abs(x) < 0.02) & (np.abs(y) < 0.012)  # inside the +z face: magenta
    front = (x > box.HALF[0] - 0.001) & (np.abs(y) < 0.012) & (np.abs(z) < 0.008)  # inside the +x face: green
    assert np.median(model.colours[top], 0).astype(int).tolist() == box.FACE_COLOURS[5].tolist()
    assert np.median(model.colours[front], 0).astype(int).tolist() == box.FACE_COLOURS[1].tolist()
    outward = np.einsum("ij,ij->i", model.normals[top], np.array([[0, 0, 1.0]]))
    assert np.median(outward) > 0.9  # normals point out of the object


def test_voting_carves_away_a_gripper_that_moves_between_grasps(box):
    views = box.views(40, gripper=True)
    voted, clean = ObjectModel.build(views, _cfg()), ObjectModel.build(box.views(40), _cfg())
    assert voted.card["extent_m"][0] < clean.card["extent_m"][0] + 0.008  # the 2 cm fingers are gone, but a rim
    everything = ObjectModel.build(views, _cfg(vote=0.45))
    assert everything.card["extent_m"][0] > 2 * box.HALF[0] + 0.02  # a loose vote keeps both fingers


def _hand_views(box, n: int = 60) -> list:
    """``n`` views in two grasps; in the second a hand (a plate 6 mm over the top face) hides the box's top
    from the views above it: the object's mask leaves the hand out. The first holds the box at its -x end."""
    rng = np.random.default_rng(0)
    hand = (np.array([0.0, 0, box.HALF[2] + 0.012]), np.array([0.02, 0.025, 0.006]))
    holds = [np.array([-0.04, 0, 0]), hand[0]]
    views = []
    for i in range(n):
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.9, 0.9)
        pose = look_at(0.4 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
        mask, image = box.render(pose, [(np.zeros(3), box.HALF)] + ([hand] if i % 2 else []))
        views.append(View(box.K, pose, mask & (image != 128).any(-1), image, i % 2, holds[i % 2]))  # the hand: grey
    return views


def _top_centre(model: ObjectModel) -> float:
    """The highest vertex over the middle of the box's top face (m)."""
    x, y, z = model.vertices.T
    return float(z[(np.abs(x) < 0.01) & (np.abs(y) < 0.01)].max())


def test_a_hand_that_hides_part_of_the_object_in_one_grasp_does_not_dent_it(box):
    views = _hand_views(box)
    assert _top_centre(ObjectModel.build(views, _cfg(grasp_vote=0))) < box.HALF[2] - 0.008  # all views: a dent
    kept = ObjectModel.build(views, _cfg())
    assert abs(_top_centre(kept) - box.HALF[2]) < 0.002  # the first grasp's views keep the top
    assert np.all(np.abs(np.array(kept.card["extent_m"]) - 2 * box.HALF) < 0.008)  # and nothing grows
    for view in views:  # one grasp: nothing to tell the hand's views apart, the plain vote
        view.grasp = 0
    one = ObjectModel.build(views, _cfg())
    assert np.array_equal(one.vertices, ObjectModel.build(views, _cfg(grasp_vote=0)).vertices)


def test_a_gripper_in_one_grasp_s_masks_is_still_carved_away(box):
    """The grasp vote keeps what one grasp's views all have, but not near that grasp's own hand: a finger in the
    masks of one grasp (half the views, and next to the box: 0.9 of all views cover it) is carved away."""
    views = box.views(40, gripper=True)
    for i, view in enumerate(views):  # box.views puts the finger at +x in odd views, at -x in even ones
        view.grasp, view.hand = i % 2, np.array([0.04 if i % 2 else -0.04, 0, 0])
    voted, clean = ObjectModel.build(views, _cfg()), ObjectModel.build(box.views(40), _cfg())
    assert voted.card["extent_m"][0] < clean.card["extent_m"][0] + 0.008
    anywhere = ObjectModel.build(views, _cfg(hand_radius_m=0))
    assert anywhere.card["extent_m"][0] > clean.card["extent_m"][0] + 0.01  # vouched for by its own grasp


def test_a_few_bad_masks_do_not_cut_the_object(box):
    views = box.views(40)
    for view in views[:2]:  # two masks lose half of the object
        view.mask[:, : box.SIZE[1] // 2] = False
    model = ObjectModel.build(views, _cfg())
    assert np.all(np.abs(np.array(model.card["extent_m"]) - 2 * box.HALF) < 0.008)
    with pytest.raises(AssertionError):  # where intersecting the masks loses it
        intersected = ObjectModel.build(views, _cfg(vote=1.0))
        assert np.all(np.abs(np.array(intersected.card["extent_m"]) - 2 * box.HALF) < 0.008)


def test_save_and_load_round_trip(box, tmp_path):
    model = ObjectModel.build(box.views(20), _cfg(voxel_mm=4.0))
    model.save(tmp_path / "m")
    back = ObjectModel.load(tmp_path / "m")
    assert np.allclose(back.vertices, model.vertices, atol=1e-6) and np.array_equal(back.faces, model.faces)
    assert np.array_equal(back.colours, model.colours) and back.card["views"] == 20


@pytest.mark.parametrize("content", [b"", b"ply\nformat ascii 1.0\nelement vertex 3\n", b"\x00\xff" * 100])
def test_a_model_file_that_is_not_one_is_named(box, tmp_path, content):
    model = ObjectModel.build(box.views(20), _cfg(voxel_mm=4.0))
    model.save(tmp_path / "m")
    (tmp_path / "m" / "mesh.ply").write_bytes(content)
    with pytest.raises(ModelError, match="mesh.ply: not"):
        ObjectModel.load(tmp_path / "m")
    with pytest.raises(ModelError, match="no object model here"):
        ObjectModel.load(tmp_path / "nothing")


def test_no_agreeing_masks_is_one_sentence(box):
    views = box.views(10)
    for view in views:
        view.mask[:] = False
    with pytest.raises(ModelError, match="masks"):
        ObjectModel.build(views, _cfg())


def test_a_thin_part_that_no_coarse_voxel_lands_on_is_kept(box):
    """A 6 mm rod sticking 4 cm out of the box (a mug's handle): the coarse pass's 1 cm voxels rarely land in
    it, yet the fine pass must see all of it."""
    rng = np.random.default_rng(0)
    rod = (np.array([0.05, 0.0, 0.0]), np.array([0.02, 0.003, 0.003]))
    views = []
    for _ in range(40):
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.9, 0.9)
        pose = look_at(0.4 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
        mask, image = box.render(pose, [(np.zeros(3), box.HALF), rod])
        views.append(View(box.K, pose, mask, image))
    grid, field = carve(views, voxel=0.002, threshold=0.95, min_views=10, search_half_extent=0.25)
    kept = grid.centres()[field.reshape(-1) >= 0.95]
    assert kept[:, 0].max() > 0.066  # the rod's tip (0.07), not the edge of a box the coarse pass drew short
    beyond = kept[kept[:, 0] > box.HALF[0] + 0.01]
    assert np.abs(beyond[:, 1:]).max() < 0.007  # and beyond the box, only the 6 mm rod (its hull a little wider)


def _views_from(box, directions) -> list:
    views = []
    for d in directions:
        pose = look_at(0.4 * d / np.linalg.norm(d))
        mask, image = box.render(pose, [(np.zeros(3), box.HALF)])
        views.append(View(box.K, pose, mask, image))
    return views


def test_a_few_views_across_the_common_line_of_sight_bound_the_depth(box):
    """As a robot turns an object: 60 views within 25 deg of +x, 6 from the sides. The plain vote lets the 60
    outvote the 6, which alone bound the box along x; weighted by direction, the 6 count as the 60 do."""
    rng = np.random.default_rng(0)
    tilt = np.radians(rng.uniform(0, 25, 60))
    turn = rng.uniform(0, 2 * np.pi, 60)
    front = np.stack([np.cos(tilt), np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn)], 1)
    sides = np.array([[0.2, 1, 0.1], [0.1, -1, 0.2], [0.2, 0.1, 1], [0.1, 0.2, -1], [0.3, 1, 1], [0.3, -1, -1.0]])
    views = _views_from(box, [*front, *sides])
    plain = ObjectModel.build(views, _cfg(direction_kernel_deg=0))
    weighted = ObjectModel.build(views, _cfg())
    assert plain.card["extent_m"][0] > 2 * box.HALF[0] + 0.008  # the depth along the common line of sight is left
    assert np.all(np.abs(np.array(weighted.card["extent_m"]) - 2 * box.HALF) < 0.008)
