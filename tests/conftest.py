import ast
import os
import shutil

import numpy as np
import pytest
from hypothesis import settings

os.environ.setdefault("OMP_NUM_THREADS", "1")

# property tests: the same examples on every run (a red CI names a case that fails again), no time limits
# on a shared 2-core machine (the first example pays for imports)
settings.register_profile("mfpose", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("mfpose")


@pytest.fixture(scope="session")
def tiny_collection(tmp_path_factory):
    """A tiny seeded simulated collection: mug and remote, 6 positions x 2 rotations, 48x85 images."""
    from mfpose.config import CollectConfig
    from mfpose.robot import collect_sim

    out = tmp_path_factory.mktemp("sim") / "tiny"
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(48, 85), grid="6x2", seed=0)
    return collect_sim(cfg, out, workers=2, show_progress=False)


@pytest.fixture(scope="session")
def multi_collection(tmp_path_factory):
    """The tiny collection again with the other object standing on a table in view in every round."""
    from mfpose.config import CollectConfig
    from mfpose.robot import collect_sim

    out = tmp_path_factory.mktemp("sim") / "multi"
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(48, 85), grid="6x2", seed=0, extra_objects=1)
    return collect_sim(cfg, out, workers=2, show_progress=False)


@pytest.fixture(scope="session")
def tiny_run(tiny_collection, tmp_path_factory):
    """A run of the tiny collection: a tiny mug Regressor (RUN/) and a SOL mug Labeler (RUN/labeler/),
    trained just long enough for the classifier to tell the mug from the empty gripper (augmenting at
    every step: the cached copies of the tiny profile give a classifier that calls the room the mug)."""
    import torch

    from mfpose.config import LabelerConfig, RegressorConfig
    from mfpose.labeler.classifier import train_labeler
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.train import train_regressor

    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("tracker") / "run"
    train_regressor(
        tiny_collection.root, run, RegressorConfig.for_profile("tiny", objects="mug", threads=1), show_progress=False
    )
    evaluate_regressor(run)  # RUN/metrics.json, as `mfpose regress train` leaves it
    train_labeler(
        tiny_collection.root,
        run,
        LabelerConfig.for_profile("tiny", object="mug", iterations=60, lr=5e-2, feature_cache=False),
        show_progress=False,
    )
    return run


@pytest.fixture(scope="session")
def imported_modules():
    """``f(tree) -> set[str]``: every module (and ``module.name``) an ``ast`` tree imports, at the top or
    inside a function; the tests that keep ground truth out of the Labeler and Segmenter use it."""

    def imports(tree: ast.AST) -> set[str]:
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
                names |= {f"{node.module}.{a.name}" for a in node.names}
        return names

    return imports


class BoxScene:
    """A 6 x 4 x 3 cm box at the object's origin, ray-cast exactly: masks and face-coloured images at any
    pose, and posed views around it (the object model's and the refinement's tests)."""

    HALF = np.array([0.03, 0.02, 0.015])
    FACE_COLOURS = np.array(
        [[220, 30, 30], [30, 200, 30], [30, 30, 220], [220, 220, 30], [30, 220, 220], [220, 30, 220]]
    )
    K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
    SIZE = (120, 160)

    def render(self, pose: np.ndarray, boxes=None) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, image)`` of axis-aligned ``boxes`` ``(centre, half)`` (default: the box) seen at ``pose``;
        the first box's faces in FACE_COLOURS (order -x, +x, -y, +y, -z, +z), the others grey."""
        from mfpose.geometry import quat_to_matrix

        boxes = boxes or [(np.zeros(3), self.HALF)]
        K, size = self.K, self.SIZE
        R, t = quat_to_matrix(pose[3:]), pose[:3]
        v, u = np.mgrid[: size[0], : size[1]] + 0.5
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
            colour[hit] = self.FACE_COLOURS[2 * axis[hit] + side[hit]] if b == 0 else 128
        return np.isfinite(best).reshape(size), colour.reshape(*size, 3)

    def views(self, n: int, gripper: bool = False) -> list:
        """``n`` views from random directions 0.4 m away; ``gripper``: a 2 cm finger on the +x end in odd
        views and on the -x end in even ones (two grasps)."""
        from mfpose.model import View
        from mfpose.model.figure import look_at

        rng = np.random.default_rng(0)
        out = []
        for i in range(n):
            az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.9, 0.9)
            pose = look_at(0.4 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
            boxes = [(np.zeros(3), self.HALF)]
            if gripper:
                boxes.append((np.array([0.04 if i % 2 else -0.04, 0, 0]), np.array([0.01, 0.01, 0.01])))
            mask, image = self.render(pose, boxes)
            out.append(View(self.K, pose, mask, image))
        return out


@pytest.fixture(scope="session")
def box():
    return BoxScene()


@pytest.fixture(scope="session")
def box_views(box):
    return box.views(40)


@pytest.fixture(scope="session")
def box_model(box_views):
    """The object model carved from 40 views of the box (the refinement's tests), by the plain vote: these tests
    hold the model fixed. (Weighted by direction, the 40 random views move it by 0.1 mm, and from a start 25 %
    too deep the refiner then settles 5.9 cm short of the truth rather than 2.8.)"""
    from mfpose.config import ModelConfig
    from mfpose.model import ObjectModel

    cfg = ModelConfig.for_profile("tiny", voxel_mm=2.0, search_half_extent_m=0.08, direction_kernel_deg=0)
    return ObjectModel.build(box_views, cfg)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh seeded generator per test: a test's numbers do not depend on which tests ran before it."""
    return np.random.default_rng(0)


def _hashes(folder):
    import hashlib

    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="session")
def object_runs(tiny_collection, tmp_path_factory):
    """``{object: run}`` for the mug and the remote of the tiny collection: a tiny raw-image Regressor (RUN/)
    and a tiny SOL Segmenter (RUN/segmenter/) trained on the simulator's masks (they stand in for the
    Labeler's, whose tests are its own)."""
    import cv2
    import numpy as np
    import torch

    from mfpose.config import RegressorConfig, SegmenterConfig
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.io import write_image
    from mfpose.labeler import mask_path
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.train import train_regressor
    from mfpose.segmenter import train_segmenter

    torch.set_num_threads(1)
    runs = {}
    for obj in ("mug", "remote"):
        run = tmp_path_factory.mktemp("library") / obj
        for f in tiny_collection.select(["train", "val", "test"], [obj]):
            gt = load_gt_mask(tiny_collection.root, f).astype(np.uint8)
            write_image(mask_path(run, f), cv2.erode(gt, np.ones((3, 3), np.uint8)) * 255)
        train_regressor(
            tiny_collection.root, run, RegressorConfig.for_profile("tiny", objects=obj, threads=1), show_progress=False
        )
        evaluate_regressor(run)
        cfg = SegmenterConfig.for_profile("tiny", setting="sol", object=obj, iterations=40)
        train_segmenter(tiny_collection.root, run, cfg, show_progress=False)
        runs[obj] = run
    return runs


@pytest.fixture
def library_of_both(object_runs, tmp_path):
    from mfpose.config import LibraryConfig
    from mfpose.library import Library

    lib = Library.open(tmp_path / "lib", create=True)
    cfg = LibraryConfig.for_profile("tiny")
    for obj in ("mug", "remote"):
        lib.add(object_runs[obj], cfg=cfg, log=lambda m: None)
    return lib


@pytest.fixture
def hashes():
    return _hashes


@pytest.fixture
def copy_run(tmp_path):
    def copy(run, name):
        dst = tmp_path / name
        shutil.copytree(run, dst)
        return dst

    return copy
