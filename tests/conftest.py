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
