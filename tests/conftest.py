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
