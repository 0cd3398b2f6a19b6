"""Multi-start refinement: starts seen along the frame's ray, the best start kept, the score as a confidence."""

import numpy as np
import pytest

from mfpose.config import RefineConfig
from mfpose.geometry import quat_to_matrix, rotation_error_deg, rotvec_to_quat
from mfpose.model.figure import look_at
from mfpose.model.object_model import ModelError
from mfpose.model.retrieval import BANK, DESCRIPTOR, RetrievalBank, segmented_crop
from mfpose.refine import Refined, Refiner, along_ray


@pytest.mark.parametrize("seed", range(4))
def test_a_start_along_another_ray_is_seen_from_the_same_side(seed):
    rng = np.random.default_rng(seed)
    view = np.concatenate([rng.normal(0, 0.1, 3) + [0, 0, 0.5], rotvec_to_quat(rng.normal(size=3))])
    position = rng.normal(0, 0.1, 3) + [0, 0, 0.6]
    start = along_ray(view, position)
    # the direction from the camera to the object, in the object's frame, is the view's
    seen = quat_to_matrix(start[3:]).T @ (position / np.linalg.norm(position))
    was = quat_to_matrix(view[3:]).T @ (view[:3] / np.linalg.norm(view[:3]))
    assert np.allclose(start[:3], position) and np.allclose(seen, was, atol=1e-9)
    same = along_ray(view, view[:3])  # the same ray: the same pose (q or -q)
    assert np.allclose(same[:3], view[:3]) and rotation_error_deg(same[3:], view[3:]) < 1e-5


def test_retrieval_restarts_from_the_training_view_that_looks_like_the_frame(box, box_views, box_model):
    bank = RetrievalBank.build(box_views, 64)
    refiner = Refiner(box_model, RefineConfig.for_profile("tiny", retrieval=3), bank)
    truth = box_views[7].pose
    mask, image = box.render(truth)
    wrong = np.concatenate([truth[:3], rotvec_to_quat(np.radians(120) * np.array([0.0, 0.6, 0.8]))])
    alone = refiner.refine(image, mask, box.K, wrong, retrieve=False)
    best = refiner.refine(image, mask, box.K, wrong, retrieve=True)
    assert alone.start == 0 and best.start > 0 and best.iou > alone.iou
    assert rotation_error_deg(best.pose[3:], truth[3:]) < 5 < rotation_error_deg(alone.pose[3:], truth[3:])


def test_retrieved_views_start_on_the_mask_when_the_given_position_is_far_off(box, box_views, box_model):
    bank = RetrievalBank.build(box_views, 64)
    truth = box_views[7].pose
    mask, image = box.render(truth)
    turn = rotvec_to_quat(np.radians(120) * np.array([0.0, 0.6, 0.8]))
    wrong = np.concatenate([truth[:3] + [0.09, -0.05, 0.12], turn])  # 16 cm off and turned: a memorised pose
    found = {}
    for on_mask in (False, True):
        cfg = RefineConfig.for_profile("tiny", retrieval=3, mask_start=on_mask)
        found[on_mask] = Refiner(box_model, cfg, bank).refine(image, mask, box.K, wrong)
    assert found[True].start > 1 and found[True].iou > found[False].iou
    assert (
        rotation_error_deg(found[True].pose[3:], truth[3:]) < 5 < rotation_error_deg(found[False].pose[3:], truth[3:])
    )
    assert np.linalg.norm(found[True].pose[:3] - truth[:3]) < 0.015


def test_the_bank_round_trips_and_finds_a_view_by_its_own_picture(box_views, tmp_path):
    bank = RetrievalBank.build(box_views[:12], 64)
    bank.save(tmp_path)
    loaded = RetrievalBank.load(tmp_path)
    assert loaded.size == 64 and np.allclose(loaded.features, bank.features, atol=1e-3)
    v = box_views[5]
    assert np.allclose(loaded.nearest(v.image, v.mask, 1)[0], v.pose)


def test_a_speck_far_off_leaves_the_views_crop_as_it_is(box_views):
    v = box_views[5]
    specked = v.mask.copy()
    far = np.unravel_index(np.argmax(np.where(v.mask, 0, np.indices(v.mask.shape).sum(0))), v.mask.shape)
    specked[far] = True  # one pixel of a Segmenter's false positive in the far corner
    crops = [segmented_crop(v.image, m, 64) for m in (v.mask, specked)]
    assert (crops[0] == crops[1]).all() and (crops[0] > 0).mean() > 0.3  # the object fills the crop, not a corner


def test_an_index_of_another_descriptor_is_not_queried(box_model, box_views, tmp_path):
    import warnings

    box_model.save(tmp_path)
    RetrievalBank.build(box_views[:4], 64).save(tmp_path)
    assert Refiner.load(tmp_path).bank.descriptor == DESCRIPTOR
    with np.load(tmp_path / BANK) as z:  # as an older mfpose wrote it: pooled features, no descriptor saved
        old = {k: z[k] for k in ("poses", "size")}
    np.savez(tmp_path / BANK, features=np.ones((4, 8), np.float16), **old)
    assert RetrievalBank.load(tmp_path).descriptor != DESCRIPTOR
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # retrieval off: nothing to say
        assert Refiner.load(tmp_path).bank is None
    with pytest.warns(UserWarning, match=f"{BANK}: an index of .* retrieval is off until `mfpose model build`"):
        assert Refiner.load(tmp_path, RefineConfig(retrieval=3)).bank is None


def test_confidence_is_one_half_at_the_lost_iou(box_model):
    refiner = Refiner(box_model, RefineConfig(lost_iou=0.4))
    pose = look_at(np.array([0.3, 0.2, 0.2]))
    assert [refiner.confidence(Refined(pose, iou, 0.0, 1)) for iou in (0.0, 0.4, 0.8, 1.0)] == [0.0, 0.5, 1.0, 1.0]


def test_a_broken_retrieval_index_is_named(box_model, tmp_path):
    box_model.save(tmp_path)
    (tmp_path / BANK).write_bytes(b"not a zip")
    with pytest.raises(ModelError, match=f"{BANK}: not a retrieval index"):
        Refiner.load(tmp_path)
    (tmp_path / BANK).unlink()
    assert Refiner.load(tmp_path).bank is None  # no index: refinement from the given pose only


@pytest.mark.parametrize(
    "snap", [{"iterations": "one", "band_px": 2}, {"iterations": 1}, [1, 2], {"iterations": -1, "band_px": 2}]
)
def test_a_model_card_whose_snap_does_not_read_is_named(box_model, tmp_path, snap):
    import json

    box_model.save(tmp_path)
    card = json.loads((tmp_path / "model.json").read_text())
    (tmp_path / "model.json").write_text(json.dumps({**card, "snap": {"iterations": 1, "band_px": 2}}))
    assert Refiner.load(tmp_path).model.card["snap"] == {"iterations": 1, "band_px": 2}
    (tmp_path / "model.json").write_text(json.dumps({**card, "snap": snap}))
    with pytest.raises(ModelError, match="model.json: its 'snap' is not"):
        Refiner.load(tmp_path)


@pytest.mark.parametrize("shift", [[0.12, -0.05, 0.0], [-0.06, 0.04, 0.15], [0.0, 0.0, -0.1]])
def test_a_start_far_off_is_moved_onto_the_mask(box, box_views, box_model, shift):
    from mfpose.refine.refiner import mask_start

    truth = box_views[11].pose
    mask, image = box.render(truth)
    far = truth + np.concatenate([shift, np.zeros(4)])
    moved = mask_start(box_model, far, box.K, mask)
    assert np.linalg.norm(moved[:3] - truth[:3]) < 0.25 * np.linalg.norm(shift)
    assert np.linalg.norm(moved[:3] - truth[:3]) < 0.035  # the splatted silhouette is a little larger
    refiner = Refiner(box_model, RefineConfig.for_profile("tiny", mask_start=True))
    best = refiner.refine(image, mask, box.K, far, retrieve=False)
    assert best.start == 1 and np.linalg.norm(best.pose[:3] - truth[:3]) < 0.015
    assert mask_start(box_model, far, box.K, np.zeros_like(mask)) is None
    tiny = np.zeros_like(mask)
    tiny[np.nonzero(mask)[0][:40], np.nonzero(mask)[1][:40]] = True  # a fragment: far too small for the object
    assert mask_start(box_model, truth, box.K, tiny) is not None
    assert mask_start(box_model, truth, box.K, tiny, max_depth_ratio=1.5) is None
