import numpy as np
import pytest

from mfpose.experiments import thesis_grid

SPLITS = ("train", "val", "test", "test2")


@pytest.fixture
def grid_rows() -> list[dict]:
    """The 28 thesis rows with seeded errors; Segmented test2 errors are 10 % lower than their Baseline's."""
    rng = np.random.default_rng(0)
    rows = []
    for e in thesis_grid():
        splits = {
            s: {
                "n": 10,
                "position_cm_mean": float(rng.uniform(2, 20)),
                "orientation_deg_mean": float(rng.uniform(5, 90)),
            }
            for s in SPLITS
        }
        rows.append(
            {
                "name": e.name,
                "run": e.run,
                "group": None if e.input == "baseline" else f"shared/{e.shared_key()}",
                "setting": e.setting,
                "object": e.object,
                "input": e.input,
                "loss": e.loss,
                "status": "done",
                "splits": splits,
                "mean_pose_baseline": {s: {"position_cm_mean": 18.0, "orientation_deg_mean": 40.0} for s in SPLITS},
            }
        )
    index = {(r["setting"], r["object"], r["loss"], r["input"]): r for r in rows}
    for (setting, obj, loss, inp), r in index.items():
        if inp == "segmented":
            base = index[(setting, obj, loss, "baseline")]["splits"]["test2"]
            r["splits"]["test2"] = {k: v * 0.9 if k != "n" else v for k, v in base.items()}
    return rows
