"""The one scale / pad-crop / mirror augmentation of the three trainers."""

import numpy as np
import pytest
import torch

from mfpose.data.augment import scale_pad_crop


def test_a_shrunken_image_lands_anywhere_or_stays_centred():
    images = torch.ones(64, 3, 40, 60)  # white on the fill: where each copy landed shows
    free, _ = scale_pad_crop(images, torch.Generator().manual_seed(0), (0.5, 0.5), 0.0, fill=0.0)
    centred, _ = scale_pad_crop(images, torch.Generator().manual_seed(0), (0.5, 0.5), 0.0, fill=0.0, centre_shrunk=True)
    assert free.shape == centred.shape == images.shape
    assert (centred[:, :, 10:30, 15:45] == 1).all() and centred.sum() == 64 * 3 * 20 * 30  # exactly in the middle
    rows = (free[:, 0].amax(2) > 0).float().argmax(1)
    assert (free.flatten(1).sum(1) == 3 * 20 * 30).all() and rows.min() == 0 and rows.max() == 20  # anywhere


def test_masks_move_with_their_images_and_the_draws_are_seeded():
    masks = torch.zeros(8, 40, 60, dtype=torch.long)
    masks[:, 10:20, 5:25] = 1
    images = masks[:, None].float().expand(-1, 3, -1, -1)
    x, y = scale_pad_crop(images, torch.Generator().manual_seed(1), (0.7, 1.3), 0.2, 0.0, mirror=True, masks=masks)
    assert ((x[:, 0] > 0.5).long() == y).float().mean() > 0.98  # bilinear and nearest differ on edges
    x2, y2 = scale_pad_crop(images, torch.Generator().manual_seed(1), (0.7, 1.3), 0.2, 0.0, mirror=True, masks=masks)
    assert torch.equal(x, x2) and torch.equal(y, y2)


@pytest.mark.parametrize("stretch", [1, 2], ids=["square pixels", "fx twice fy"])
def test_a_turned_camera_moves_the_label_where_the_turned_image_has_the_object(tiny_collection, stretch):
    """Project the object's surface with the turned label: the points land on the turned true mask (as
    often as the unturned label's land on the unturned mask), and with the opposite turn they do not;
    for rolls, pans and tilts, with square pixels or not. The same for the object moved along its ray."""
    from mfpose.data.augment import move_along_ray, turn_camera
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.geometry import pose_compose, pose_inverse, project_points, quat_inverse, quat_rotate, rotvec_to_quat
    from mfpose.model.evaluate import reference

    ds = tiny_collection
    h, w = ds.image_size[0], ds.image_size[1] * stretch
    K = np.diag([stretch, 1.0, 1.0]) @ ds.K
    K[0, 2] = (ds.K[0, 2] + 0.5) * stretch - 0.5  # pixel centres at integers, as project_points has them
    points = {o: reference(ds, o).surface(400)[0] for o in ("mug", "remote")}

    def hits(label_to_cam, label, obj, mask):
        pose = pose_compose(label_to_cam, label)
        u, v = project_points(quat_rotate(pose[3:], points[obj]) + pose[:3], K).T.round().astype(int)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        return ok.sum(), (mask[v[ok], u[ok]] > 0.5).mean() if ok.any() else 0.0

    def off_centre(f):  # px from the principal point: there a wrong roll moves the object off its mask
        c = pose_compose(pose_compose(pose_inverse(ds.camera_to_robot), ds.origin_pose(f.object)), f.pose)
        return np.linalg.norm(project_points(c[:3], ds.K) - ds.K[:2, 2])

    candidates = [f for f in ds.select(objects=["mug", "remote"]) if load_gt_mask(ds.root, f).sum() > 40]
    frames = [f for f in candidates if off_centre(f) > 12][:6]
    assert len(frames) == 6
    masks = torch.tensor(np.stack([load_gt_mask(ds.root, f) for f in frames]), dtype=torch.float32)
    masks = masks.repeat_interleave(stretch, dim=2)
    A = np.stack([pose_compose(pose_inverse(ds.camera_to_robot), ds.origin_pose(f.object)) for f in frames])
    labels = torch.tensor(np.stack([f.pose for f in frames]))
    images = masks[:, None].repeat(1, 3, 1, 1)
    for s in (0.7, 1.3):  # the object moved along its ray: its points land on the zoomed mask, to first order
        zoomed, new = move_along_ray(images, labels, torch.tensor(A), K, torch.full((6,), s, dtype=torch.float64))
        for i, f in enumerate(frames):
            base = hits(A[i], f.pose, f.object, masks[i].numpy())[1]
            seen = hits(A[i], new[i].numpy(), f.object, zoomed[i, 0].numpy())[1]
            unmoved = hits(A[i], f.pose, f.object, zoomed[i, 0].numpy())[1]
            camera = pose_compose(A[i], new[i].numpy())[:3], pose_compose(A[i], f.pose)[:3]
            assert np.allclose(camera[0] * s, camera[1]) and seen > base - 0.1, (s, f.frame_id, base, seen)
            if s < 1:  # the label left where it was spills off the shrunken object
                assert unmoved < 0.6, (s, f.frame_id, unmoved)
    turns = [(2, 50.0), (2, -120.0), (2, 180.0), (1, 7.0), (0, -7.0)]  # roll, roll, roll, pan, tilt
    for axis, deg in turns:
        q = torch.from_numpy(rotvec_to_quat(np.tile(np.eye(3)[axis] * np.radians(deg), (6, 1))))
        turned, new = turn_camera(images, labels, torch.tensor(A), K, q)
        _, back = turn_camera(images, labels, torch.tensor(A), K, quat_inverse(q))
        assert turned.shape == images.shape
        for i, f in enumerate(frames):
            base = hits(A[i], f.pose, f.object, masks[i].numpy())[1]
            n, seen = hits(A[i], new[i].numpy(), f.object, turned[i, 0].numpy())
            assert n > 40 and seen > base - 0.1, (axis, deg, f.frame_id, base, seen)
            if abs(deg) < 180:  # the other way round misses
                assert hits(A[i], back[i].numpy(), f.object, turned[i, 0].numpy())[1] < 0.5, (axis, deg)


def test_random_camera_turns_stay_within_their_limits_and_are_seeded():
    from mfpose.data.augment import random_camera_turns
    from mfpose.geometry import quat_rotate, rotation_error_deg

    q = random_camera_turns(500, torch.Generator().manual_seed(4), 30.0, 10.0)
    assert q.shape == (500, 4) and torch.allclose(q.norm(dim=1), torch.ones(500, dtype=q.dtype))
    assert torch.equal(q, random_camera_turns(500, torch.Generator().manual_seed(4), 30.0, 10.0))
    axis = quat_rotate(q.numpy(), np.array([0.0, 0.0, 1.0]))  # where the optical axis goes: pan and tilt only
    off_axis = np.degrees(np.arccos(np.clip(axis[:, 2], -1, 1)))
    assert off_axis.max() <= np.hypot(10, 10) + 1e-6 and off_axis.max() > 8
    assert rotation_error_deg(q.numpy(), np.array([0, 0, 0, 1.0])).max() <= 30 + np.hypot(10, 10) + 1e-6
    rolls = random_camera_turns(200, torch.Generator().manual_seed(4), 30.0)
    assert np.allclose(quat_rotate(rolls.numpy(), np.array([0.0, 0.0, 1.0])), [0, 0, 1])  # a roll keeps the axis
    assert rotation_error_deg(rolls.numpy(), np.array([0, 0, 0, 1.0])).max() > 25


def test_camera_effects_change_images_reproducibly():
    import torch

    from mfpose.data.augment import camera_effects

    x = torch.rand(4, 3, 24, 24)
    a = camera_effects(x, torch.Generator().manual_seed(3), 1.0)
    b = camera_effects(x, torch.Generator().manual_seed(3), 1.0)
    assert torch.equal(a, b) and not torch.allclose(a, x, atol=1e-3)
    assert a.min() >= 0 and a.max() <= 1 and a.dtype == x.dtype
    blurred = camera_effects(torch.zeros(1, 3, 24, 24).index_fill_(3, torch.tensor([12]), 1.0), torch.Generator(), 1.0)
    assert blurred[0, :, :, 11].mean() > 0  # a line spreads to its neighbours


def test_occluders_cover_the_object_and_come_from_other_frames():
    import torch

    from mfpose.data.augment import paste_occluders

    x = torch.stack([torch.full((3, 40, 60), float(i)) / 4 for i in range(4)])
    centres = torch.tensor([[10.0, 10.0], [50.0, 30.0], [30.0, 20.0], [5.0, 35.0]])
    gen = torch.Generator().manual_seed(0)
    y, hidden = paste_occluders(x, gen, 6, centres)
    assert hidden.any(1).any(1).all()  # 6 tries at 1/2 each: every image got one (for this seed)
    for i in range(4):
        assert not torch.any(y[i][:, hidden[i]] == x[i, 0, 0, 0])  # pasted pixels are another frame's
        assert torch.equal(y[i][:, ~hidden[i]], x[i][:, ~hidden[i]])
        ys, xs = torch.nonzero(hidden[i], as_tuple=True)
        near = (xs.float() - centres[i, 0]).abs().min() < 12 and (ys.float() - centres[i, 1]).abs().min() < 12
        assert near


def test_segmenter_labels_turn_background_under_occluders():
    import torch

    from mfpose.config import SegmenterConfig
    from mfpose.segmenter.train import augment

    images = torch.stack([torch.full((3, 32, 32), 40 * i, dtype=torch.uint8) for i in range(3)])
    labels = torch.zeros(3, 32, 32, dtype=torch.long)
    labels[:, 8:24, 8:24] = 1
    cfg = SegmenterConfig.for_profile(
        "tiny", occluders=4, scale_range=(1.0, 1.0), pad_fraction=0.0, mirror=False, colour_jitter=0.0
    )
    x, y = augment(images, labels, cfg, torch.Generator().manual_seed(1))
    assert (y == 0).sum() > (labels == 0).sum()  # some object pixels are now hidden
    changed = (x * 255 - images.float()).abs().sum(1) > 1
    assert torch.all(y[changed & (labels == 1)] == 0)


def test_pasted_objects_carry_their_labels_and_leave_the_rest_alone():
    from mfpose.data.augment import paste_objects

    x = torch.stack([torch.full((3, 40, 60), 0.1 * i) for i in range(4)])
    labels = torch.zeros(4, 40, 60, dtype=torch.long)
    x[2, :, 5:15, 10:30], labels[2, 5:15, 10:30] = 0.9, 1  # one image has an object, of another colour
    x[3, :, 20:30, 40:50], labels[3, 20:30, 40:50] = 0.7, 2
    y, pasted = paste_objects(x, labels, torch.Generator().manual_seed(0), 1.0, scale=(0.5, 1.5))
    got = pasted != labels
    assert got[0].any() and got[1].any()  # the background-only images got an object (for this seed)
    for i in range(4):
        new = pasted[i][got[i]]
        assert torch.all(new > 0)  # a paste adds object pixels only
        for cls, colour in ((1, 0.9), (2, 0.7)):
            assert torch.allclose(y[i][:, got[i] & (pasted[i] == cls)], torch.tensor(colour))
        assert torch.equal(y[i][:, ~got[i]], x[i][:, ~got[i]])
    again = paste_objects(x, labels, torch.Generator().manual_seed(0), 1.0, scale=(0.5, 1.5))
    assert torch.equal(again[0], y) and torch.equal(again[1], pasted)


def test_no_paste_keeps_the_batch_and_the_random_draws():
    from mfpose.data.augment import paste_objects

    x, labels = torch.rand(3, 3, 16, 16), torch.randint(0, 2, (3, 16, 16))
    gen = torch.Generator().manual_seed(5)
    y, pasted = paste_objects(x, labels, gen, 0.0)
    assert torch.equal(y, x) and torch.equal(pasted, labels)
    assert torch.equal(gen.get_state(), torch.Generator().manual_seed(5).get_state())  # earlier runs repeat


def test_the_segmenter_learns_its_object_pasted_on_frames_without_it():
    from mfpose.config import SegmenterConfig
    from mfpose.segmenter.train import augment

    images = torch.zeros(4, 3, 32, 32, dtype=torch.uint8)
    labels = torch.zeros(4, 32, 32, dtype=torch.long)
    images[0, :, 4:12, 4:12], labels[0, 4:12, 4:12] = 200, 1  # one object frame, three noclass frames
    cfg = SegmenterConfig.for_profile(
        "tiny", paste_objects=1.0, scale_range=(1.0, 1.0), pad_fraction=0.0, mirror=False, colour_jitter=0.0
    )
    x, y = augment(images, labels, cfg, torch.Generator().manual_seed(0))
    assert (y[1:] == 1).any((1, 2)).all()  # every noclass frame now holds the object
    assert torch.allclose(x[1:].permute(1, 0, 2, 3)[:, y[1:] == 1], torch.tensor(200 / 255))
