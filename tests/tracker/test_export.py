import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import read_image_checked
from mfpose.tracker import Tracker, TrackerError
from mfpose.tracker.export import export_module, exported_tracker, load_exported
from mfpose.tracker.tracker import SegmenterNet


def frames(ds, n=3):
    return [
        read_image_checked(ds.image_path(f)) for f in ds.select("test2")[:: max(1, len(ds.select("test2")) // n)][:n]
    ]


@pytest.mark.parametrize("format", [pytest.param("onnx", marks=pytest.mark.slow), "torchscript"])
def test_exported_runtime_gives_the_same_poses_as_pytorch(tiny_run, tiny_collection, tmp_path, format):
    tracker = Tracker.load(tiny_run)  # Regressor + the Labeler's head on its base
    exported = exported_tracker(tracker, tmp_path, tiny_collection.image_size, format)
    assert exported.runtime == format and exported.filter is not tracker.filter
    for image in frames(tiny_collection):
        a, b = tracker.update(image), exported.update(image)
        assert np.abs(a.raw_pose - b.raw_pose).max() < 1e-4 and abs(a.confidence - b.confidence) < 1e-4


@pytest.mark.parametrize("threshold", [None, 0.2])
def test_exported_segmenter_gives_the_same_masks(stand_in_segmenter, tmp_path, threshold):
    import torch

    net = SegmenterNet(stand_in_segmenter, threshold).eval()
    onnx = load_exported(export_module(net, torch.rand(1, 3, 32, 48), tmp_path / "segmenter.onnx"))
    x = torch.rand(1, 3, 32, 48)
    assert torch.equal(onnx(x), net(x)) and net(x).any()
    with pytest.raises(TrackerError, match="exported for images"):
        onnx(torch.rand(1, 3, 40, 48))


def test_crop_runs_refuse_to_export_and_the_cli_exports(random_posenet, tiny_run, tmp_path):
    import torch

    random_posenet.cropper = object()
    with pytest.raises(TrackerError, match="cannot be exported"):
        export_module(random_posenet, torch.rand(1, 3, 16, 16), tmp_path / "x.onnx")
    r = CliRunner().invoke(app, ["export", str(tiny_run), str(tmp_path / "ts"), "--format", "torchscript"])
    assert r.exit_code == 0, r.output
    assert "exported for 48x85 images" in r.output and (tmp_path / "ts" / "posenet.pt").is_file()
