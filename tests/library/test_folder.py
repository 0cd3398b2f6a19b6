import json

import numpy as np
import pytest

from mfpose.config import LibraryConfig, RegressorConfig
from mfpose.data.dataset import read_image_checked
from mfpose.library import Library, LibraryError
from mfpose.tracker import Tracker

CFG = LibraryConfig.for_profile("tiny")


def _poses(folder, ds):
    tracker = Tracker.load(folder, segment=True, presence=False)
    return np.stack([tracker.update(read_image_checked(ds.image_path(f))).raw_pose for f in ds.select("test")[:4]])


def test_adding_an_object_never_changes_the_others(object_runs, tiny_collection, tmp_path, hashes):
    lib = Library.open(tmp_path / "lib", create=True)
    lib.add(object_runs["mug"], cfg=CFG, log=lambda m: None)
    mug = lib.folder("mug")
    before, poses = hashes(mug), _poses(mug, tiny_collection)
    presence = lib.presence_heads(["mug"]).weight.clone()
    card = lib.add(object_runs["remote"], cfg=CFG, log=lambda m: None)
    lib = Library.open(tmp_path / "lib")
    assert lib.names == ["mug", "remote"] and hashes(mug) == before  # byte-identical files
    assert np.array_equal(_poses(mug, tiny_collection), poses)  # and byte-identical predictions
    assert np.array_equal(lib.presence_heads().weight[0].numpy(), presence[0].numpy())
    assert card["object"] == "remote" and card["metrics"]["splits"]["test"]["n"] > 0
    assert card["base"]["name"] == "efficientnet_lite0" and 0 <= card["presence"]["recall"] <= 1
    assert card["presence"]["test"]["n_object"] == len(tiny_collection.select("test", ["remote"]))
    assert not any(p.name.startswith(".adding") for p in (tmp_path / "lib" / "objects").iterdir())
    lib.remove("remote")
    assert Library.open(tmp_path / "lib").names == ["mug"] and hashes(mug) == before
    assert not (tmp_path / "lib" / "objects" / "remote").exists()


def test_another_base_a_taken_name_and_a_foreign_folder_are_refused(
    library_of_both, object_runs, tiny_collection, copy_run, tmp_path
):
    from mfpose.regressor.train import train_regressor

    lib = library_of_both
    with pytest.raises(LibraryError, match="already holds 'mug'"):
        lib.add(object_runs["mug"], cfg=CFG)
    other = copy_run(object_runs["mug"], "mug_stride8")
    for f in ("checkpoint.pt", "config.json", "metrics.json"):
        (other / f).unlink()
    train_regressor(
        tiny_collection.root,
        other,
        RegressorConfig.for_profile("tiny", objects="mug", threads=1, base_end="stride8"),
        show_progress=False,
    )
    with pytest.raises(LibraryError, match="stride8.*the library's heads read efficientnet_lite0 cut at stride16"):
        lib.add(other, name="mug8", cfg=CFG)
    assert lib.names == ["mug", "remote"] and not (lib.root / "objects" / "mug8").exists()
    no_segmenter = copy_run(object_runs["mug"], "bare")
    import shutil

    shutil.rmtree(no_segmenter / "segmenter")
    with pytest.raises(LibraryError, match="no Segmenter"):
        lib.add(no_segmenter, name="bare", cfg=CFG)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("a user's file")
    with pytest.raises(LibraryError, match="not a library"):
        Library.open(tmp_path / "mine", create=True)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "a user's file"
    with pytest.raises(LibraryError, match="no object 'cup'"):
        lib.remove("cup")
    info = json.loads((lib.root / "library.json").read_text())
    assert list(info["objects"]) == ["mug", "remote"] and info["base"]["end"] == "stride16"
    (tmp_path / "old").mkdir()  # the first format's presence units read pooled features
    (tmp_path / "old" / "library.json").write_text(json.dumps({**info, "version": 1}))
    with pytest.raises(LibraryError, match="older mfpose"):
        Library.open(tmp_path / "old")


def test_pasted_copies_teach_the_unit_other_backgrounds(object_runs, tiny_collection, tmp_path, copy_run):
    import cv2

    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        cv2.imwrite(str(photos / f"p{i}.png"), rng.integers(0, 256, (60, 100, 3), dtype=np.uint8))
    cfg = LibraryConfig.for_profile("tiny", paste_backgrounds=str(photos), paste_copies=2)
    card = Library.open(tmp_path / "lib", create=True).add(object_runs["mug"], cfg=cfg, log=lambda m: None)
    plain = len(tiny_collection.select(["train", "val"], ["mug"]))  # each has a Labeler mask (the fixture's)
    assert card["presence"]["n_object"] == 3 * plain  # the frames and two pasted copies of each
    assert card["presence"]["n_other"] > 2 * plain  # as many photos alone, and the other frames
    bare = copy_run(object_runs["mug"], "no_masks")
    import shutil

    shutil.rmtree(bare / "masks")
    with pytest.raises(LibraryError, match="no Labeler masks"):  # the unit learns where the object is from them
        Library.open(tmp_path / "lib2", create=True).add(bare, cfg=cfg)
