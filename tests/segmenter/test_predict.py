import json
import shutil

import numpy as np
import pytest
import torch

from mfpose.config import SegmenterConfig
from mfpose.data.dataset import NOCLASS, Dataset, read_image_checked
from mfpose.segmenter.models import build_model
from mfpose.segmenter.predict import Segmenter, apply_mask, latency_ms, segment_dataset, segmented_path
from mfpose.segmenter.train import SegmenterError


def _images(ds, n=3):
    frames = ds.select("test", ["mug"])[:n]
    return np.stack([read_image_checked(ds.image_path(f)) for f in frames])


def test_predict_gives_class_masks_at_the_input_resolution(tiny_collection, trained_run):
    seg = Segmenter.load(trained_run)
    assert seg.classes == ["background", "mug"] and not seg.model.training
    images = _images(tiny_collection)
    masks = seg.predict(images)
    assert masks.shape == images.shape[:3] and masks.dtype == np.uint8 and set(np.unique(masks)) <= {0, 1}
    assert np.array_equal(seg.predict(list(images)), masks)
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        assert torch.equal(seg.logits(x).argmax(1).to(torch.uint8), torch.from_numpy(masks))
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\) uint8"):
        seg.predict(images.astype(np.float32))


def test_a_network_at_another_size_is_resized_to_and_from():
    cfg = SegmenterConfig.for_profile("tiny", pretrained=False, image_size=(32, 48))
    model = build_model(cfg, 3)
    torch.nn.init.normal_(model.head.low_classifier.weight)
    seg = Segmenter(model, ["background", "a", "b"], cfg)
    seen = []
    model.register_forward_pre_hook(lambda m, args: seen.append(tuple(args[0].shape[-2:])))
    with torch.no_grad():
        assert seg.logits(torch.rand(2, 3, 50, 90)).shape == (2, 3, 50, 90)
    assert seen == [(32, 48)]
    assert latency_ms(seg, (50, 90), repeats=2, warmup=1) > 0


def test_no_trained_segmenter_is_one_sentence(tmp_path):
    with pytest.raises(SegmenterError, match="no Segmenter checkpoint; run `mfpose segment train` first"):
        Segmenter.load(tmp_path)


def _run_copy(trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    return run


def test_segment_dataset_writes_every_frame_and_resumes(tiny_collection, trained_run, tmp_path):
    run = _run_copy(trained_run, tmp_path)
    s = segment_dataset(run, tiny_collection.root, show_progress=False)
    frames = [f for f in tiny_collection.frames if f.object in ("mug", NOCLASS)]
    assert (s["frames"], s["written"], s["kept"], s["skipped"]) == (len(frames), len(frames), 0, {})
    assert set(s["splits"]) == {"train", "val", "test", "test2", "test2_bg"}
    assert not (run / "segmented" / "images" / "remote").exists()  # a mug Segmenter segments mug (and noclass) frames
    seg = Segmenter.load(run)
    f = frames[0]
    image = read_image_checked(tiny_collection.image_path(f))
    expected = apply_mask(image, seg.predict(image[None])[0])
    written = read_image_checked(segmented_path(run, f), tiny_collection.image_size)
    assert np.abs(written.astype(int) - expected).mean() < 3  # the same picture, through JPEG
    log = json.loads((run / "segmented" / "segment_log.json").read_text())
    assert log["summary"] == s and len(log["frames"]) == len(frames)

    # resumable: a deleted image is redone, the others are kept
    segmented_path(run, frames[1]).unlink()
    mtime = segmented_path(run, frames[2]).stat().st_mtime_ns
    s = segment_dataset(run, None, ["train", "test"], show_progress=False)  # the training data by default
    n = len([f for f in frames if f.split in ("train", "test")])
    assert (s["frames"], s["written"], s["kept"]) == (n, 1, n - 1)
    assert segmented_path(run, frames[1]).is_file() and segmented_path(run, frames[2]).stat().st_mtime_ns == mtime
    assert not list((run / "segmented").rglob("*.tmp*"))


def test_bad_images_are_skipped_and_named(tiny_collection, trained_run, tmp_path):
    import cv2

    run = _run_copy(trained_run, tmp_path)
    data = tmp_path / "data"
    shutil.copytree(tiny_collection.root, data)
    ds = Dataset.load(data)
    corrupt, small = ds.select("test2", ["mug"])[:2]
    ds.image_path(corrupt).write_bytes(b"not a jpeg")
    cv2.imwrite(str(ds.image_path(small)), np.zeros((10, 10, 3), np.uint8))
    s = segment_dataset(run, data, show_progress=False)
    assert set(s["skipped"]) == {corrupt.frame_id, small.frame_id}
    assert s["skipped"][corrupt.frame_id].startswith(f"{ds.image_path(corrupt)}: image cannot be read")
    assert "is 10x10, the dataset says 48x85" in s["skipped"][small.frame_id]
    assert s["written"] == s["frames"] - 2 and not segmented_path(run, corrupt).exists()
    shutil.copy(tiny_collection.image_path(corrupt), ds.image_path(corrupt))  # fixed: only it is done
    s = segment_dataset(run, data, show_progress=False)
    assert (s["written"], list(s["skipped"])) == (1, [small.frame_id]) and segmented_path(run, corrupt).is_file()
