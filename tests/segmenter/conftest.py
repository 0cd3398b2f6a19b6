import shutil

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def masks_run(tiny_collection, tmp_path_factory):
    """A run folder holding "Labeler masks" for the train/val/test object frames of the tiny collection.

    They stand in for `mfpose label run` (whose tests are the Labeler's): the simulator's masks,
    eroded by a pixel so that they are approximate, written where the Labeler writes its masks.
    """
    import cv2
    import numpy as np

    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.io import write_image
    from mfpose.labeler import mask_path

    run = tmp_path_factory.mktemp("seg") / "masks_run"
    for f in tiny_collection.select(["train", "val", "test"]):
        if f.object != "noclass":
            gt = load_gt_mask(tiny_collection.root, f).astype(np.uint8)
            write_image(mask_path(run, f), cv2.erode(gt, np.ones((3, 3), np.uint8)) * 255)
    return run


@pytest.fixture
def new_run(masks_run, tmp_path):
    """A fresh run folder with the masks (and nothing else) of ``masks_run``."""
    run = tmp_path / "run"
    shutil.copytree(masks_run, run)
    return run


@pytest.fixture(scope="session")
def trained_run(tiny_collection, masks_run, tmp_path_factory):
    """A tiny fast SOL mug Segmenter, trained once; copy it before writing into it."""
    from mfpose.config import SegmenterConfig
    from mfpose.segmenter import train_segmenter

    run = tmp_path_factory.mktemp("seg") / "trained"
    shutil.copytree(masks_run, run)
    cfg = SegmenterConfig.for_profile("tiny", setting="sol", object="mug", iterations=30)
    train_segmenter(tiny_collection.root, run, cfg, show_progress=False)
    return run
