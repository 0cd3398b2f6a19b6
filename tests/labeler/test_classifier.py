import shutil

import pytest
import torch

from mfpose.config import LabelerConfig
from mfpose.data.dataset import NOCLASS, Dataset
from mfpose.labeler.classifier import (
    GapHiRes,
    LabelerError,
    augment,
    checkpoint_path,
    frozen_features,
    labeler_classes,
    load_checkpoint,
    load_model,
    lr_at,
    train_labeler,
)

torch.set_num_threads(1)


def test_gap_hires_head_on_vgg16_is_the_thesis_head():
    m = GapHiRes(["noclass", "mug"], "vgg16", "conv5_3_hires", (1024, 1024), pretrained=False)
    assert (m.fc6.in_channels, m.fc6.out_channels, m.fc6.kernel_size, m.fc6.bias is not None) == (
        512,
        1024,
        (3, 3),
        True,
    )
    assert (m.fc7.in_channels, m.fc7.out_channels, m.fc7.kernel_size, m.fc7.bias is not None) == (
        1024,
        1024,
        (3, 3),
        True,
    )
    assert (m.fc8.in_channels, m.fc8.out_channels, m.fc8.kernel_size, m.fc8.bias is not None) == (1024, 2, (1, 1), True)
    assert not any(isinstance(x, torch.nn.MaxPool2d) for x in list(m.backbone.body)[-8:])  # no pool4/pool5
    with torch.no_grad():
        logits, cams = m(torch.rand(1, 3, 48, 88))
    assert cams.shape == (1, 2, 6, 11)  # stride 8
    assert torch.allclose(logits, cams.mean((2, 3)))  # GAP of the fc8 maps


def test_profiles():
    t = LabelerConfig.for_profile("thesis")
    assert (t.backbone, t.backbone_end, t.lr, t.batch_size, t.image_size, t.head_channels) == (
        "vgg16",
        "conv5_3_hires",
        5e-5,
        32,
        (240, 427),
        (1024, 1024),
    )
    assert 3000 <= t.iterations <= 5000 and t.weight_decay == 1e-4 and not t.freeze_backbone
    assert LabelerConfig.for_profile("cpu").backbone == "efficientnet_lite0"
    assert LabelerConfig.for_profile("cpu", backbone="vgg16").backbone_end == "conv5_3_hires"
    assert LabelerConfig.from_json(t.to_json()) == t
    with pytest.raises(ValueError, match="unknown labeler profile"):
        LabelerConfig.for_profile("huge")
    c = LabelerConfig(lr=1.0, lr_final_fraction=0.1, iterations=10)
    assert lr_at(c, 0) == 1.0 and abs(lr_at(c, 10) - 0.1) < 1e-12 and abs(lr_at(c, 5) - 0.1**0.5) < 1e-12


def test_classes_sol_mol_and_clear_errors(tiny_collection):
    ds = tiny_collection
    assert labeler_classes(ds, LabelerConfig(setting="sol", object="mug")) == [NOCLASS, "mug"]
    assert labeler_classes(ds, LabelerConfig(setting="mol")) == [NOCLASS, "mug", "remote"]
    with pytest.raises(LabelerError, match="needs --object"):
        labeler_classes(ds, LabelerConfig(setting="sol"))
    with pytest.raises(LabelerError, match="'pitcher' is not in the dataset"):
        labeler_classes(ds, LabelerConfig(setting="sol", object="pitcher"))


def _copy_without(ds: Dataset, tmp_path, drop) -> Dataset:
    root = tmp_path / "copy"
    shutil.copytree(ds.root, root)
    out = Dataset.load(root)
    out.frames = [f for f in out.frames if not drop(f)]
    out.save()
    return Dataset.load(root)


def test_no_noclass_images_or_an_empty_class_fail_with_one_sentence(tiny_collection, tmp_path):
    cfg = LabelerConfig.for_profile("tiny", setting="mol")
    ds = _copy_without(tiny_collection, tmp_path, lambda f: f.object == NOCLASS)
    with pytest.raises(LabelerError, match="no noclass images in split train"):
        train_labeler(ds.root, tmp_path / "run1", cfg, show_progress=False)
    ds = _copy_without(tiny_collection, tmp_path / "b", lambda f: f.object == "remote" and f.split == "train")
    with pytest.raises(LabelerError, match="class 'remote' has no images in split train"):
        train_labeler(ds.root, tmp_path / "run2", cfg, show_progress=False)


def test_augment_keeps_size_and_range_and_is_seeded():
    imgs = torch.randint(0, 256, (4, 3, 40, 60), dtype=torch.uint8)
    cfg = LabelerConfig(scale_range=(0.7, 1.3), pad_fraction=0.2)
    a = augment(imgs, cfg, torch.Generator().manual_seed(1))
    b = augment(imgs, cfg, torch.Generator().manual_seed(1))
    assert a.shape == (4, 3, 40, 60) and a.dtype == torch.float32
    assert 0 <= a.min() and a.max() <= 1 and torch.equal(a, b)
    assert not torch.allclose(a, imgs.float() / 255)


@pytest.mark.parametrize("cache", [False, True])  # augment at every step / cached features of augmented copies
def test_training_resumes_exactly_and_checkpoints_load_weights_only(tiny_collection, tmp_path, cache):
    cfg = LabelerConfig.for_profile("tiny", object="mug", iterations=12, checkpoint_every=5, feature_cache=cache)
    full = train_labeler(tiny_collection.root, tmp_path / "a", cfg, show_progress=False)
    assert full.step == 12 and set(full.accuracy) == {"val", "test", "test2"}
    assert full.weights.startswith("imagenet")

    part = train_labeler(tiny_collection.root, tmp_path / "b", cfg, show_progress=False, stop_after=7)
    assert part.step == 7
    state = torch.load(checkpoint_path(tmp_path / "b"), weights_only=True)
    assert {"model", "optimizer", "scheduler", "step", "config", "rng"} <= set(state) and state["step"] == 7
    with pytest.raises(LabelerError, match="stopped at step 7"):
        load_model(tmp_path / "b")
    resumed = train_labeler(tiny_collection.root, tmp_path / "b", cfg, show_progress=False)
    assert resumed.resumed_from == 7 and resumed.step == 12
    a, b = load_checkpoint(checkpoint_path(tmp_path / "a")), load_checkpoint(checkpoint_path(tmp_path / "b"))
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]]
    assert abs(a["history"][-1]["lr"] - cfg.lr * cfg.lr_final_fraction) < 1e-9  # exponential decay to the end

    again = train_labeler(tiny_collection.root, tmp_path / "a", cfg, show_progress=False)  # done: no more steps
    assert again.step == 12 and again.resumed_from == 12


def test_frozen_features_are_the_backbone_on_seeded_augmented_copies():
    cfg = LabelerConfig(augment_copies=3, seed=4)
    bb = GapHiRes(["noclass", "mug"], "efficientnet_lite0", "stride16", (8, 8), pretrained=False).backbone
    bb.freeze()
    imgs = torch.randint(0, 256, (5, 3, 32, 48), dtype=torch.uint8)
    f = frozen_features(bb, imgs, cfg, batch=2)
    assert f.shape == (15, 112, 2, 3) and f.dtype == torch.float16
    assert torch.equal(f, frozen_features(bb, imgs, cfg, batch=2))  # a resumed run rebuilds the same copies
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    views = [augment(imgs[i : i + 2], cfg, gen) for _ in range(3) for i in range(0, 5, 2)]
    with torch.no_grad():
        assert torch.allclose(f.float(), bb(torch.cat(views)).half().float())
    assert not torch.allclose(f[:5].float(), f[5:10].float())  # the copies differ


def test_checkpoint_of_another_model_is_refused(tiny_collection, tmp_path):
    cfg = LabelerConfig.for_profile("tiny", object="mug", iterations=2)
    train_labeler(tiny_collection.root, tmp_path, cfg, show_progress=False)
    other = LabelerConfig.for_profile("tiny", object="remote", iterations=2)
    with pytest.raises(LabelerError, match="checkpoint of another labeler"):
        train_labeler(tiny_collection.root, tmp_path, other, show_progress=False)
    torch.save({"something": torch.zeros(1)}, checkpoint_path(tmp_path))
    with pytest.raises(LabelerError, match="not an mfpose checkpoint"):
        load_checkpoint(checkpoint_path(tmp_path))
    checkpoint_path(tmp_path).write_bytes(b"garbage")
    with pytest.raises(LabelerError, match="not an mfpose checkpoint"):
        load_checkpoint(checkpoint_path(tmp_path))
