import numpy as np
import pytest
import torch

from mfpose.config import RegressorConfig
from mfpose.data.dataset import Dataset, read_image_checked
from mfpose.data.images import load_float_images
from mfpose.geometry import (
    quat_inverse,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    random_quaternions,
    rotation_error_deg,
)
from mfpose.regressor.crop import ObjectCropper
from mfpose.regressor.predict import RegressorError, load_regressor, predict_poses
from mfpose.regressor.train import train_regressor

K = np.array([[300.0, 0, 200], [0, 300, 120], [0, 0, 1]])
CAMERA_TO_ROBOT = np.r_[0.1, -0.4, 0.6, quat_normalize(np.array([0.3, -0.2, 0.1, 0.9]))]  # turned off the axes
ORIGIN = np.r_[0.5, 0.1, 0.2, quat_normalize(np.array([0.1, 0.2, -0.3, 0.9]))]


def cropper(**kw):
    return ObjectCropper(K, CAMERA_TO_ROBOT, {"mug": ORIGIN}, 0.2, 16, **kw)


def test_the_view_along_the_ray_is_fixed_by_the_allocentric_rotation():
    # an object seen with one allocentric rotation anywhere in the image: the ray it is seen along,
    # in the object's own frame, is the same (what the crop shows depends on nothing else)
    rng = np.random.default_rng(0)
    c = cropper(allocentric=True)
    positions = rng.uniform(-0.3, 0.3, (50, 3))
    q_allo = np.broadcast_to(random_quaternions(1, rng), (50, 4))
    q_label = quat_multiply(quat_inverse(c.ray_turn(positions, ["mug"] * 50)), q_allo)
    in_cam, to_cam = c._in_camera(positions, ["mug"] * 50)
    ray = in_cam[:, :3] / np.linalg.norm(in_cam[:, :3], axis=1, keepdims=True)
    q_cam = quat_multiply(to_cam[:, 3:], q_label)
    seen = quat_rotate(quat_inverse(q_cam), ray)  # the ray in the object's frame
    assert np.allclose(seen, seen[0], atol=1e-9)
    # while the same label rotation at those positions is seen along rays up to tens of degrees apart
    same = quat_rotate(quat_inverse(quat_multiply(to_cam[:, 3:], q_allo)), ray)
    assert np.degrees(np.arccos(np.clip(same @ same[0], -1, 1))).max() > 20


class _FixedOrientation(torch.nn.Module):
    """Stands in for a Regressor whose orientation sibling answers ``q`` whatever it sees."""

    def __init__(self, q):
        super().__init__()
        self.q = torch.as_tensor(q, dtype=torch.float32)

    def orientation_features(self, x):
        return x

    def orientation(self, f):
        return self.q.expand(len(f), 4)


def test_the_crops_rotation_is_turned_back_to_the_label_frame():
    rng = np.random.default_rng(1)
    positions = rng.uniform(-0.3, 0.3, (8, 3))
    images = torch.rand(8, 3, 240, 400)
    q = random_quaternions(1, rng)[0]
    allo = cropper(allocentric=True)
    labels = allo.orientation(_FixedOrientation(q), images, positions, ["mug"] * 8)
    back = allo.to_allocentric(torch.cat([torch.tensor(positions, dtype=torch.float32), labels], 1), ["mug"] * 8)
    assert np.allclose(rotation_error_deg(back[:, 3:].numpy(), np.broadcast_to(q, (8, 4))), 0, atol=0.05)
    assert rotation_error_deg(labels[0].numpy(), labels[1].numpy()) > 1  # the turn depends on the position
    plain = cropper().orientation(_FixedOrientation(q), images, positions, ["mug"] * 8)
    assert np.allclose(plain.numpy(), q, atol=1e-6)  # without it the sibling's answer is the label
    assert (
        ObjectCropper.from_json(allo.to_json()).allocentric
        and not ObjectCropper.from_json({k: v for k, v in allo.to_json().items() if k != "allocentric"}).allocentric
    )  # a cropper saved before the option reads as off


def test_an_allocentric_regressor_trains_and_the_tracker_runs_it(tiny_collection, tmp_path, monkeypatch):
    from mfpose.tracker import Tracker

    def tiny(**kw):
        return RegressorConfig.for_profile(
            "tiny", objects="mug", threads=1, orientation_crop=24, orientation_end="stride8", **kw
        )

    jitters, boxes = [], ObjectCropper.boxes

    def recorded(self, positions, objects, jitter=0.0, gen=None):
        jitters.append(jitter)
        return boxes(self, positions, objects, jitter, gen)

    monkeypatch.setattr(ObjectCropper, "boxes", recorded)
    allo = train_regressor(
        tiny_collection.root, tmp_path / "allo", tiny(allocentric=True, crop_jitter=0.3), show_progress=False
    )
    monkeypatch.undo()
    assert 0.3 in jitters  # the config's jitter reaches the training crops
    plain = train_regressor(tiny_collection.root, tmp_path / "plain", tiny(), show_progress=False)
    ds = Dataset.load(tiny_collection.root)
    frames = ds.select("test", ["mug"])[:4]
    images = load_float_images([ds.image_path(f) for f in frames], ds.image_size)
    model, cfg, norm, c = load_regressor(allo)
    assert cfg.allocentric and c.allocentric
    pred = predict_poses(model, norm, images, c)
    c.allocentric = False  # the same network's raw answers: the turn is applied at inference
    raw = predict_poses(model, norm, images, c)
    assert not np.allclose(raw[:, 3:], pred[:, 3:], atol=1e-4)
    plain_model, _, plain_norm, plain_cropper = load_regressor(plain)
    plain_pred = predict_poses(plain_model, plain_norm, images, plain_cropper)
    # and in training: the same seed and data without the option give another network
    assert not np.allclose(plain_pred[:, 3:], raw[:, 3:], atol=1e-4)
    tracker = Tracker.load(allo)
    for f, want in zip(frames, pred):
        assert np.allclose(tracker.update(read_image_checked(ds.image_path(f))).raw_pose, want, atol=1e-5)
    with pytest.raises(RegressorError, match="needs --orientation-crop"):
        train_regressor(
            tiny_collection.root,
            tmp_path / "none",
            RegressorConfig.for_profile("tiny", objects="mug", threads=1, allocentric=True),
            show_progress=False,
        )


def test_the_crop_jitter_shifts_and_scales_the_window_by_up_to_its_fraction():
    c, positions = cropper(), np.tile([0.02, -0.03, 0.05], (2000, 1))
    plain = c.boxes(positions, ["mug"] * len(positions)).numpy().astype(np.float64)
    width = plain[:, 3] - plain[:, 1]
    centre = lambda b: (b[:, 1:3] + b[:, 3:5]) / 2  # noqa: E731
    for jitter in (0.1, 0.25):
        gen = torch.Generator().manual_seed(0)
        moved = c.boxes(positions, ["mug"] * len(positions), jitter=jitter, gen=gen).numpy().astype(np.float64)
        shift = np.abs(centre(moved) - centre(plain)) / width[:, None]  # per image axis, in windows
        scale = np.abs((moved[:, 3] - moved[:, 1]) / width - 1)
        for change in (shift, scale):  # up to the jitter, and the whole range of it is used
            assert change.max() <= jitter + 1e-4 and change.max() > 0.95 * jitter
