"""Rendered training views (issue 14): turned labels, renders that sit where their labels say, and the
Regressor training on them."""

import json
import shutil

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.config import RegressorConfig
from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import Dataset
from mfpose.data.validate import validate_dataset
from mfpose.model import ObjectModel
from mfpose.model.carve import View
from mfpose.model.views import turned_labels

runner = CliRunner(env={"COLUMNS": "240"})


def test_turned_labels_keep_the_position_and_turn_by_at_most_max_deg(rng):
    labels = np.concatenate([rng.normal(size=(5, 3)), Rotation.random(5, random_state=1).as_quat()], axis=1)
    for max_deg in (0.0, 10.0, 179.0):
        turned = turned_labels(labels, 200, max_deg, np.random.default_rng(2))
        source = [int(np.argmin(np.linalg.norm(labels[:, :3] - t[:3], axis=1))) for t in turned]
        assert np.allclose(turned[:, :3], labels[source, :3])
        angle = (Rotation.from_quat(labels[source, 3:]).inv() * Rotation.from_quat(turned[:, 3:])).magnitude()
        assert np.degrees(angle).max() <= max_deg + 1e-6
        if max_deg:
            assert np.degrees(angle).max() > 0.8 * max_deg  # and do turn that far
    with pytest.raises(ValueError, match="labels must be"):
        turned_labels(labels[:, :6], 3, 10.0, np.random.default_rng(0))


@pytest.fixture(scope="module")
def model_and_views(tiny_collection, tmp_path_factory):
    """A mug model carved from the simulator's masks (standing in for the Labeler's) and 12 views of it."""
    tmp = tmp_path_factory.mktemp("views")
    shutil.copytree(tiny_collection.root / "gt_masks", tmp / "run" / "masks" / "images")
    data = str(tiny_collection.root)
    r = runner.invoke(app, ["model", "build", data, str(tmp / "run"), "--object", "mug", "--profile", "tiny"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["model", "views", data, str(tmp / "run" / "model"), str(tmp / "views"), "--count", "12"])
    assert r.exit_code == 0, r.output
    return ObjectModel.load(tmp / "run" / "model"), Dataset.load(tmp / "views"), tmp


def test_each_view_shows_the_model_where_its_label_puts_it(model_and_views, tiny_collection):
    model, views, tmp = model_and_views
    assert validate_dataset(views.root) == [] and len(views.select("train", ["mug"])) == 12
    assert (views.root / "contact_sheet.png").is_file()
    assert json.loads((views.root / "views.json").read_text())["max_deg"] == 30.0
    train = Dataset.poses(tiny_collection.select("train", ["mug"]))
    for f in views.frames:
        assert np.isclose(np.linalg.norm(train[:, :3] - f.pose[:3], axis=1), 0).any()  # a training frame's place
        image = cv2.imread(str(views.image_path(f)))
        u, v, _, inside = View(views.K, label_in_camera(views, f), image[..., 0] > 0).project(model.vertices)
        on_object = image[v[inside], u[inside]].max(axis=1) > 0
        assert inside.mean() > 0.95 and on_object.mean() > 0.95


def test_the_regressor_trains_on_the_views_and_refuses_foreign_ones(model_and_views, tiny_collection, monkeypatch):
    import mfpose.regressor.train as train_module
    from mfpose.regressor.predict import RegressorError

    _, views, tmp = model_and_views
    seen = []
    real_loader = train_module.load_float_images
    monkeypatch.setattr(
        train_module, "load_float_images", lambda paths, *a: seen.extend(paths) or real_loader(paths, *a)
    )
    cfg = RegressorConfig.for_profile("tiny", objects="mug", threads=1, iterations=2, rendered_views=str(views.root))
    train_module.train_regressor(tiny_collection.root, tmp / "reg", cfg, show_progress=False)
    assert sum(str(views.root) in str(p) for p in seen) == 12
    assert len(seen) == 12 + len(tiny_collection.select("train", ["mug"]))

    info = json.loads((views.root / "dataset.json").read_text())
    info["camera"]["K"][0][0] *= 1.1
    other = tmp / "other"
    shutil.copytree(views.root, other)
    (other / "dataset.json").write_text(json.dumps(info))
    with pytest.raises(RegressorError, match="another camera"):
        cfg = RegressorConfig.for_profile("tiny", objects="mug", threads=1, iterations=2, rendered_views=str(other))
        train_module.train_regressor(tiny_collection.root, tmp / "reg2", cfg, show_progress=False)
    r = runner.invoke(app, ["model", "views", str(tiny_collection.root), str(tmp / "run" / "model"), str(other)])
    assert r.exit_code == 1 and "not empty" in r.output
