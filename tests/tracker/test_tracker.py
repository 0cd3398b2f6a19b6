import numpy as np
import pytest
import torch

from mfpose.data.dataset import NOCLASS, Dataset, read_image_checked
from mfpose.data.images import load_float_images
from mfpose.regressor.predict import load_regressor, predict_poses
from mfpose.regressor.siblings import SiblingEnsemble
from mfpose.tracker import Tracker, TrackerError
from mfpose.tracker.sources import DatasetSource
from mfpose.tracker.track import summarise
from mfpose.tracker.tracker import SegmenterNet


def test_tracker_gives_the_regressors_poses_with_one_shared_base(tiny_run, tiny_collection):
    tracker, plain = Tracker.load(tiny_run, filter="cv"), Tracker.load(tiny_run, fold=False)
    assert tracker.presence_signal == "classifier" and tracker.object_name == "mug"
    assert tracker.net.share_base and tracker.net.classifier.backbone is None  # the head reads the Regressor's base
    assert tracker.camera is not None and tracker.stages() == ["preprocess", "regress", "filter"]
    ds = Dataset.load(tiny_collection.root)
    frames = ds.select("test", ["mug"])[:3]
    model, _, norm, cropper = load_regressor(tiny_run)
    expected = predict_poses(model, norm, load_float_images([ds.image_path(f) for f in frames], ds.image_size), cropper)
    for f, want in zip(frames, expected):
        est = tracker.update(read_image_checked(ds.image_path(f)))
        assert np.allclose(est.raw_pose, want, atol=1e-5)
        assert set(est.latency_ms) == {"preprocess", "regress", "filter", "total"} and 0 <= est.confidence <= 1
        assert abs(np.linalg.norm(est.pose[3:]) - 1) < 1e-6
    # ... through copies made for the CPU (batch norms folded, channels-last weights), not the networks as loaded
    norms = [[m for m in t.net.modules() if isinstance(m, torch.nn.BatchNorm2d)] for t in (tracker, plain)]
    assert not norms[0] and norms[1]
    assert all(p.is_contiguous(memory_format=torch.channels_last) for p in tracker.net.parameters() if p.dim() == 4)


def test_noclass_frames_are_flagged_lost(tiny_run, tiny_collection):
    tracker = Tracker.load(tiny_run, filter="slerp")
    records = [
        (f, tracker.update(f.image))
        for f in DatasetSource(Dataset.load(tiny_collection.root), "test2", ["mug", NOCLASS])
    ]
    s = summarise(records, tracker.stages(), 1.0)
    assert s["noclass_frames"] >= 5 and s["noclass_flagged_lost"] >= 0.8  # absent object: lost, not a confident pose
    assert s["object_frames_lost"] <= 0.2
    assert {"filtered", "raw"} == set(s["accuracy"]) and s["accuracy"]["raw"]["n"] == sum(
        f.object == "mug" for f, _ in records
    )


def test_segment_stage_gives_the_mask_confidence_and_the_pasted_input(random_posenet, stand_in_segmenter):
    tracker = Tracker(
        random_posenet,
        SegmenterNet(stand_in_segmenter),
        stand_in_segmenter.classes,
        "mug",
        "slerp",
        mask_reference=0.05,
    )
    assert tracker.presence_signal == "mask" and tracker.stages() == ["preprocess", "segment", "regress", "filter"]
    image = np.zeros((48, 85, 3), np.uint8)
    image[10:30, 20:50] = (255, 40, 40)  # the "object": 600 px, 15 % of the image
    image[35:, :, 1] = 200  # green clutter, not the object
    est = tracker.update(image)
    assert est.mask.sum() == 600 and est.confidence == 1.0 and not est.lost
    pasted = torch.tensor(image * est.mask[..., None]).permute(2, 0, 1)[None].float() / 255
    assert np.allclose(
        est.raw_pose, random_posenet(pasted)[0][0].detach().numpy(), atol=1e-6
    )  # the Regressor saw the object on black
    empty = tracker.update(np.full((48, 85, 3), 30, np.uint8))
    assert empty.lost and empty.confidence == 0.0 and tracker.filter.state is None


def test_the_filter_restarts_after_a_loss():
    a, b = np.array([0, 0, 0.5, 0, 0, 0, 1.0]), np.array([0.2, 0, 0.5, 0, 0, 0.6, 0.8])
    outputs = iter([(a, 0.9), (a, 0.9), (b, 0.9), (b, 0.1), (b, 0.9)])
    stub = lambda x: (lambda p, c: (torch.tensor(p)[None], torch.tensor([c])))(*next(outputs))  # noqa: E731
    tracker = Tracker(stub, filter="slerp", has_presence=True)
    image = np.zeros((8, 8, 3), np.uint8)
    poses = [tracker.update(image) for _ in range(5)]
    assert [p.lost for p in poses] == [False, False, False, True, False]
    assert 0 < poses[2].pose[0] < 0.2  # smoothed towards b
    assert np.allclose(poses[4].pose, b)  # re-detected: starts afresh from the measurement


def test_load_and_update_fail_with_one_sentence(tiny_run, tmp_path):
    with pytest.raises(TrackerError, match=f"^{tmp_path}: no Regressor to track with"):
        Tracker.load(tmp_path)
    with pytest.raises(TrackerError, match="no Segmenter"):
        Tracker.load(tiny_run, segment=True)
    with pytest.raises(TrackerError, match="no Segmenter"):
        Tracker.load(tiny_run, refine=True)  # refinement compares with the Segmenter's mask
    with pytest.raises(TrackerError, match="cannot run without it"):
        Tracker.load(tiny_run, refine=True, segment=False)
    tracker = Tracker.load(tiny_run, presence=False)
    assert tracker.presence_signal == "none" and tracker.update(np.zeros((48, 85, 3), np.uint8)).confidence == 1.0
    with pytest.raises(TrackerError, match="RGB uint8"):
        tracker.update(np.zeros((48, 85), np.float32))


def test_load_runs_the_runs_segmenter(tiny_run, tiny_collection, tmp_path):
    import shutil

    import cv2

    from mfpose.config import SegmenterConfig
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.io import write_image
    from mfpose.labeler import mask_path
    from mfpose.segmenter import train_segmenter

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    for f in tiny_collection.select(["train"], ["mug"]):  # stand-ins for the Labeler's masks
        write_image(
            mask_path(run, f), cv2.erode(load_gt_mask(tiny_collection.root, f).astype(np.uint8), np.ones((3, 3))) * 255
        )
    train_segmenter(
        tiny_collection.root, run, SegmenterConfig.for_profile("tiny", setting="sol", object="mug"), show_progress=False
    )
    tracker = Tracker.load(run, segment=True)
    assert tracker.presence_signal == "mask" and tracker.mask_class == 1 and tracker.net.classifier is None
    frame = tiny_collection.select("test", ["mug"])[0]
    est = tracker.update(read_image_checked(tiny_collection.image_path(frame)))
    assert est.mask.shape == (48, 85) and est.latency_ms["segment"] > 0
    assert est.confidence == pytest.approx(min(1.0, est.mask.mean() / tracker.mask_reference))
    with pytest.raises(TrackerError, match="no object model to refine with"):
        Tracker.load(run, refine=True)
    (run / "model").mkdir()
    (run / "model" / "model.json").write_text("{}")
    with pytest.raises(TrackerError, match="mesh.ply: the model's mesh is missing"):
        Tracker.load(run, refine=True)


def test_an_image_of_another_size_is_resized_once_said_or_refused(tiny_run, tiny_collection):
    """Images of another size than training gave other poses without a word (issue 17)."""
    import cv2

    ds = Dataset.load(tiny_collection.root)
    image = read_image_checked(ds.image_path(ds.select("test", ["mug"])[0]))
    big = cv2.resize(image, (170, 96), interpolation=cv2.INTER_CUBIC)
    said = []
    tracker = Tracker.load(tiny_run, report=said.append)
    assert tracker.image_size == (48, 85)
    poses = [tracker.update(big).raw_pose for _ in range(2)]
    want = tracker.update(cv2.resize(big, (85, 48), interpolation=cv2.INTER_AREA)).raw_pose
    assert np.allclose(poses, want, atol=1e-6)
    assert said == ["the images are 96x170, this run was trained on 48x85: resizing them to 48x85"]
    with pytest.warns(UserWarning, match="resizing them to 48x85"):
        Tracker.load(tiny_run).update(big)
    with pytest.raises(TrackerError, match=r"^the image is 96x170 but this run was trained on 48x85 images; [^.]*\)$"):
        Tracker.load(tiny_run, on_size_mismatch="refuse").update(big)
    with pytest.raises(TrackerError, match="choose resize or refuse"):
        Tracker.load(tiny_run, on_size_mismatch="stretch")


def test_a_resized_input_gets_its_mask_at_its_own_size(random_posenet, stand_in_segmenter):
    tracker = Tracker(
        random_posenet,
        SegmenterNet(stand_in_segmenter),
        stand_in_segmenter.classes,
        "mug",
        image_size=(48, 85),
        report=lambda m: None,
    )
    image = np.zeros((96, 170, 3), np.uint8)
    image[20:60, 40:100] = (255, 40, 40)
    est = tracker.update(image)
    assert est.mask.shape == (96, 170) and est.mask[20:60, 40:100].all() and est.mask.sum() == 40 * 60


def test_an_object_threshold_takes_the_pixels_that_some_object_is_likely_enough_to_hold(stand_in_segmenter):
    # the stand-in's object probability is sigmoid(10 r - 5) of the red channel r: 0.05, 0.27, 0.73 here
    x = torch.zeros(1, 3, 1, 3)
    x[0, 0, 0] = torch.tensor([0.2, 0.4, 0.6])
    assert SegmenterNet(stand_in_segmenter)(x).tolist() == [[[0, 0, 1]]]  # the likeliest class
    assert SegmenterNet(stand_in_segmenter, 0.2)(x).tolist() == [[[0, 1, 1]]]
    assert SegmenterNet(stand_in_segmenter, 0.04)(x).tolist() == [[[1, 1, 1]]]
    noise = torch.rand(2, 3, 8, 8)
    assert torch.equal(SegmenterNet(stand_in_segmenter, 0.5)(noise), SegmenterNet(stand_in_segmenter)(noise))

    class ThreeClasses:  # background 0.5, the first object 0.2, the second 0.3, everywhere
        model, classes = torch.nn.Identity(), ["background", "a", "b"]

        def logits(self, images):
            return torch.log(torch.tensor([0.5, 0.2, 0.3]))[None, :, None, None].expand(len(images), 3, 2, 2)

    assert SegmenterNet(ThreeClasses())(x).unique().tolist() == [0]
    assert SegmenterNet(ThreeClasses(), 0.45)(x).unique().tolist() == [2]  # the likelier object
    assert SegmenterNet(ThreeClasses(), 0.55)(x).unique().tolist() == [0]


def test_the_tracker_is_importable_from_the_package_which_stays_light():
    import subprocess
    import sys

    code = (
        "import sys, mfpose; assert 'torch' not in sys.modules; from mfpose import Tracker; print(Tracker.__module__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "mfpose.tracker.tracker"


def _box_seen(box, box_views):
    """``(camera, truth, mask, image, labels)``: the box at one of its views' poses, with camera = robot = origin
    (labels are camera poses) and the Segmenter's class map its true mask."""
    from mfpose.tracker.overlay import CameraModel

    identity = np.array([0, 0, 0, 0, 0, 0, 1.0])
    camera = CameraModel(box.K, box.SIZE, identity, {"box": identity})
    truth = box_views[11].pose
    mask, image = box.render(truth)
    return camera, truth, mask, image, torch.from_numpy(mask.astype(np.int64))[None]


class _CropRegressor(torch.nn.Module):
    """Stands in for a cropping Regressor: its pose is ``pose``; its orientation sibling, asked at any other
    position, answers ``truth``'s orientation (it would, on a crop that shows the object as training's did)."""

    def __init__(self, pose, truth, cropper):
        super().__init__()
        self.pose, self.truth, self.cropper, self.asked = pose, truth, cropper, []

    def forward(self, x):
        return torch.tensor(self.pose)[None], torch.ones(1)

    def orientation_at(self, x, positions):
        self.asked.append(np.asarray(positions[0]))
        return torch.tensor(self.truth[3:])[None]


@pytest.mark.parametrize("recrop", [True, False])
def test_recrop_looks_again_where_the_mask_or_refinement_moves_the_crop_beyond_its_training_jitter(
    box, box_views, box_model, recrop
):
    from mfpose.config import RefineConfig, RegressorConfig
    from mfpose.geometry import quat_multiply, rotation_error_deg, rotvec_to_quat
    from mfpose.refine import Refiner
    from mfpose.regressor.crop import ObjectCropper

    camera, truth, mask, image, labels = _box_seen(box, box_views)
    identity = camera.camera_to_robot
    turned = quat_multiply(truth[3:], rotvec_to_quat(np.radians([0, 0, 40.0])))
    cropper = ObjectCropper(box.K, identity, {"box": identity}, 0.2, 16)
    refiner = Refiner(box_model, RefineConfig.for_profile("tiny", recrop=recrop))

    def track(position):
        net = _CropRegressor(np.r_[position, turned], truth, cropper)
        tracker = Tracker(
            net,
            lambda x: labels,
            ["noclass", "box"],
            "box",
            camera=camera,
            refiner=refiner,
            regressor_config=RegressorConfig(crop_jitter=0.1),
        )
        return tracker.update(image), net

    # 3 cm to the side: the mask's centre moves the crop by 0.15 of its width, beyond the jitter of 0.1
    est, net = track(truth[:3] + [0.03, 0, 0])
    plain = refiner.refine(image, mask, box.K, net.pose, retrieve=False)
    assert rotation_error_deg(plain.pose[3:], truth[3:]) > 10  # the outline alone keeps most of the turn
    if recrop:
        assert np.linalg.norm(net.asked[0] - truth[:3]) < 0.003  # the box's centre, at the Regressor's depth
        assert rotation_error_deg(est.raw_pose[3:], truth[3:]) < 3
        assert np.linalg.norm(est.raw_pose[:3] - truth[:3]) < 0.01
    else:
        assert not net.asked and np.allclose(est.raw_pose, plain.pose)
    # 25 % too far along the right ray: the mask's centre says nothing, the refined depth scales the crop
    est, net = track(1.25 * truth[:3])
    if recrop:
        deeper = refiner.refine(image, mask, box.K, net.pose, retrieve=False)
        assert len(net.asked) == 1 and np.allclose(net.asked[0], deeper.pose[:3])  # at the refined position
        assert rotation_error_deg(est.raw_pose[3:], truth[3:]) < 3
    assert not track(truth[:3] + [0.01, 0, 0])[1].asked  # 0.05 of the window: inside the jitter
    with pytest.raises(TrackerError, match="has none"):
        Tracker(
            lambda x: None,
            lambda x: labels,
            ["noclass", "box"],
            "box",
            camera=camera,
            refiner=Refiner(box_model, RefineConfig.for_profile("tiny", recrop=True)),
        )


class _Member(torch.nn.Module):
    """An orientation sibling that answers one quaternion ``(4,)`` whatever it sees."""

    def __init__(self, q):
        super().__init__()
        self.q = torch.tensor(q, dtype=torch.float32)

    def forward(self, f):
        return self.q[None].expand(len(f), 4)


class _EnsembleRegressor(torch.nn.Module):
    """Stands in for a PoseNet whose Regressor has three orientation members (``regressor.orientation``, a
    SiblingEnsemble): its pose is ``position`` and the members' chordal mean."""

    def __init__(self, position, quats):
        super().__init__()
        members = iter([_Member(q) for q in quats])
        self.regressor = torch.nn.Module()
        self.regressor.orientation = SiblingEnsemble(lambda: next(members), len(quats), rotation=True).eval()
        self.position = torch.tensor(position, dtype=torch.float32)

    def forward(self, x):
        q = self.regressor.orientation(torch.zeros(len(x), 1))
        return torch.cat([self.position[None].expand(len(x), 3), q], 1), torch.ones(len(x))


def _track_members(box_model, seen, position, quats, **cfg):
    """The first estimate of a refining tracker whose Regressor has members answering ``quats``; ``seen``:
    ``(camera, labels, image)`` of :func:`_box_seen`; ``cfg``: the tiny RefineConfig's overrides."""
    from mfpose.config import RefineConfig
    from mfpose.refine import Refiner

    camera, labels, image = seen
    refiner = Refiner(box_model, RefineConfig.for_profile("tiny", **cfg))
    net = _EnsembleRegressor(position, quats)
    return Tracker(net, lambda x: labels, ["noclass", "box"], "box", camera=camera, refiner=refiner).update(image)


def test_members_that_agree_keep_their_turn_and_refinement_gives_the_position(box, box_views, box_model):
    from mfpose.config import RefineConfig
    from mfpose.geometry import quat_multiply, rotation_error_deg, rotvec_to_quat
    from mfpose.refine import Refiner

    camera, truth, mask, image, labels = _box_seen(box, box_views)
    tilted = quat_multiply(truth[3:], rotvec_to_quat(np.radians([8.0, 0, 0])))  # the outline sees a tilt
    start = np.r_[truth[:3] + [0.01, 0, 0], tilted]

    def track(turns, agreed_deg):
        quats = [quat_multiply(tilted, rotvec_to_quat(np.radians(t))) for t in turns]
        return _track_members(box_model, (camera, labels, image), start[:3], quats, agreed_deg=agreed_deg)

    plain = Refiner(box_model, RefineConfig.for_profile("tiny")).refine(image, mask, box.K, start, retrieve=False)
    assert rotation_error_deg(plain.pose[3:], tilted) > 1  # refinement turns the start (by 2 deg)
    close = [[0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0]]  # within 0.6 deg of their mean
    est = track(close, agreed_deg=3.0)
    assert rotation_error_deg(est.raw_pose[3:], est.regressor_pose[3:]) < 1e-4  # the members' turn
    assert 0.3 < est.members_deg < 0.6  # the spread the vote read, reported with the estimate
    own = Refiner(box_model, RefineConfig.for_profile("tiny")).refine(image, mask, box.K, est.regressor_pose, False)
    assert np.allclose(est.raw_pose[:3], own.pose[:3], atol=1e-6)  # the refined position
    assert np.linalg.norm(est.raw_pose[:3] - truth[:3]) < np.linalg.norm(start[:3] - truth[:3])
    apart = [[10.0, 0, 0], [-10.0, 0, 0], [0, 10.0, 0]]  # 6-8 deg from their mean: they do not agree
    for turns, agreed in ((apart, 3.0), (close, 0.0)):
        est = track(turns, agreed)
        assert rotation_error_deg(est.raw_pose[3:], est.regressor_pose[3:]) > 1  # the refined turn
    assert est.members_deg == float("inf")  # agreed_deg = 0: no vote, nothing read


def test_the_members_spread_is_the_farthest_member_from_their_mean(rng):
    from mfpose.geometry import quat_multiply, rotvec_to_quat
    from mfpose.tracker.tracker import members_spread_deg

    q = rotvec_to_quat(rng.normal(size=3))
    turned = [quat_multiply(q, rotvec_to_quat(np.radians([0, 0, a]))) for a in (-6.0, 0.0, 6.0)]
    members = torch.tensor(np.stack(turned))[:, None]  # (heads, B=1, 4)
    assert abs(members_spread_deg([members]) - 6.0) < 1e-6
    flipped = members * torch.tensor([1.0, -1.0, 1.0])[:, None, None]  # q and -q are one rotation
    assert abs(members_spread_deg([flipped]) - 6.0) < 1e-6
    assert members_spread_deg([members[:1].expand(3, 1, 4)]) < 1e-3  # three of one: they agree
    assert members_spread_deg([]) == float("inf")  # a single sibling, an exported network: no vote


def test_members_that_disagree_search_the_turn_about_the_objects_axis(box, box_views, box_model):
    from mfpose.geometry import quat_multiply, rotation_error_deg, rotvec_to_quat

    camera, truth, mask, image, labels = _box_seen(box, box_views)
    turned = quat_multiply(truth[3:], rotvec_to_quat(np.radians([0, 0, 40.0])))  # 40 deg about the box's z

    def track(turns, **cfg):
        quats = [quat_multiply(turned, rotvec_to_quat(np.radians(t))) for t in turns]
        return _track_members(box_model, (camera, labels, image), truth[:3] + [0.005, 0, 0], quats, **cfg)

    apart = [[6.0, 0, 0], [-6.0, 0, 0], [0, 6.0, 0]]  # 4-5 deg from their mean
    assert rotation_error_deg(track(apart).raw_pose[3:], truth[3:]) > 10  # the outline alone keeps the turn
    found = track(apart, spin_deg=40.0, spin_spread_deg=3.0)
    assert rotation_error_deg(found.raw_pose[3:], truth[3:]) < 3  # the start turned back by 40 deg settles there
    kept = track(apart, spin_deg=40.0, spin_spread_deg=3.0, spin_margin=1.0)  # no score beats the refined by 1
    assert np.allclose(kept.raw_pose, track(apart).raw_pose)
    close = [[0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0]]  # agreeing members: no search
    assert rotation_error_deg(track(close, spin_deg=40.0, spin_spread_deg=3.0).raw_pose[3:], truth[3:]) > 10


def test_the_robots_hand_in_front_of_the_object_is_left_out_of_refinement(box, box_views, box_model):
    from mfpose.config import RefineConfig
    from mfpose.geometry import rotation_error_deg
    from mfpose.refine import Refiner

    camera, truth, mask, image, _ = _box_seen(box, box_views)
    ys, _ = np.nonzero(mask)
    top = int(ys.min() + 0.45 * (ys.max() - ys.min()))
    v, u = np.mgrid[:top, : box.SIZE[1]] + 0.5
    ee = np.array([0.0, 0, 0.3, 0, 0, 0, 1])  # the gripper 0.3 m in front of the camera, the box behind it
    hand = 0.3 * np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(box.K).T - ee[:3]  # E's frame
    camera.hands["box"] = hand  # a plate over the rows above 45 % of the box's height
    cut = mask.copy()
    cut[:top] = False
    labels = torch.from_numpy(cut.astype(np.int64))[None]

    def track(ee_pose, **cfg):
        refiner = Refiner(box_model, RefineConfig.for_profile("tiny", prior_deg=30, **cfg))
        net = _CropRegressor(truth, truth, None)
        return Tracker(net, lambda x: labels, ["noclass", "box"], "box", camera=camera, refiner=refiner).update(
            image, ee_pose=ee_pose
        )

    def errors(est):
        return np.linalg.norm(est.raw_pose[:3] - truth[:3]), rotation_error_deg(est.raw_pose[3:], truth[3:])

    held = track(ee)
    for blind in (track(None), track(ee, hand=False)):  # no gripper pose, or told to ignore the hand
        assert errors(blind)[0] > 0.03 and errors(held)[0] < 0.01  # the cut edge taken for the box's, or not
        assert rotation_error_deg(held.raw_pose[3:], blind.raw_pose[3:]) < 0.01  # the turn is the whole mask's
        assert blind.refined_iou < held.refined_iou - 0.1  # counted where the hand is not, the nearer box explains more


def test_the_mask_is_snapped_onto_the_image_as_the_models_own_masks_were(box, box_views, box_model):
    import cv2

    from mfpose.config import RefineConfig
    from mfpose.model import ObjectModel
    from mfpose.refine import Refiner

    camera, truth, mask, image, _ = _box_seen(box, box_views)
    soft = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8))  # a Segmenter's border, 3 px too wide
    labels = torch.from_numpy(soft.astype(np.int64))[None]

    def track(card: dict):
        model = ObjectModel(box_model.vertices, box_model.faces, box_model.normals, box_model.colours, card)
        refiner = Refiner(model, RefineConfig.for_profile("tiny"))
        net = _CropRegressor(truth, truth, None)
        return Tracker(net, lambda x: labels, ["noclass", "box"], "box", camera=camera, refiner=refiner).update(image)

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    snap = {"iterations": 3, "band_px": 3}
    plain, snapped = track(box_model.card), track({**box_model.card, "snap": snap})
    depth_error = [abs(est.raw_pose[2] - truth[2]) for est in (plain, snapped)]
    assert depth_error[0] > 0.03 and depth_error[1] < min(0.01, depth_error[0] / 5)  # the wide mask pulls the box
    # 4.8 cm nearer; snapped, 0.5. The mask given out is the one the pose was fitted to: snapped where the model's were
    assert (plain.mask == soft.astype(bool)).all() and iou(snapped.mask, mask) > 0.95 > iou(soft.astype(bool), mask)
