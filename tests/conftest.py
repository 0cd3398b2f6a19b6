import ast
import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def tiny_collection(tmp_path_factory):
    """A tiny seeded simulated collection: mug and remote, 6 positions x 2 rotations, 48x85 images."""
    from mfpose.config import CollectConfig
    from mfpose.data.sim.collect import collect_sim

    out = tmp_path_factory.mktemp("sim") / "tiny"
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(48, 85), grid="6x2", seed=0)
    return collect_sim(cfg, out, workers=2, show_progress=False)


@pytest.fixture(scope="session")
def tiny_run(tiny_collection, tmp_path_factory):
    """A run of the tiny collection: a tiny mug Regressor (RUN/) and a SOL mug Labeler (RUN/labeler/),
    trained just long enough for the classifier to tell the mug from the empty gripper (augmenting at
    every step: the cached copies of the tiny profile give a classifier that calls the room the mug)."""
    import torch

    from mfpose.config import LabelerConfig, RegressorConfig
    from mfpose.labeler.classifier import train_labeler
    from mfpose.regressor.train import train_regressor

    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("tracker") / "run"
    train_regressor(tiny_collection.root, run, RegressorConfig.for_profile("tiny", objects="mug", threads=1), show_progress=False)
    train_labeler(tiny_collection.root, run, LabelerConfig.for_profile("tiny", object="mug", iterations=60, lr=5e-2, feature_cache=False),
                  show_progress=False)  # fmt: skip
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
