import numpy as np
import pytest

from mfpose.data.dataset import NOCLASS
from mfpose.io import write_image
from mfpose.tracker.sources import DatasetSource, FolderSource, SourceError, VideoSource, open_source


def image(value: int) -> np.ndarray:
    return np.full((16, 24, 3), value, np.uint8)


def test_folder_in_natural_order_reports_unreadable_and_missing_frames(tmp_path):
    for i in (1, 2, 10):
        write_image(tmp_path / f"frame{i}.png", image(10 * i))
    (tmp_path / "frame3.png").write_bytes(b"not a png")
    (tmp_path / "frame4.png").symlink_to(tmp_path / "gone.png")  # a frame that went missing
    (tmp_path / "notes.txt").write_text("ignored")
    frames = list(open_source(tmp_path))
    assert [f.name for f in frames] == ["frame1.png", "frame2.png", "frame3.png", "frame4.png", "frame10.png"]
    assert [f.image is None for f in frames] == [False, False, True, True, False]
    assert (
        "frame3.png: image cannot be read" in frames[2].error and "frame4.png: image file is missing" in frames[3].error
    )
    assert frames[4].image[0, 0, 0] == 100 and frames[0].truth is None
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SourceError, match="no images"):
        FolderSource(empty)


def test_video_file_frames_come_out_rgb(tmp_path):
    import cv2

    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 12, (24, 16))
    for _ in range(4):
        writer.write(np.ascontiguousarray(np.broadcast_to([0, 0, 200], (16, 24, 3)).astype(np.uint8)))  # BGR red
    writer.release()
    src = open_source(path)
    assert isinstance(src, VideoSource) and src.fps == pytest.approx(12)
    frames = list(src)
    assert len(frames) == 4 and frames[0].name == "frame_000000"
    assert frames[0].image.shape == (16, 24, 3) and frames[0].image[8, 12, 0] > 150 > frames[0].image[8, 12, 2]
    with pytest.raises(SourceError, match="cannot be opened"):
        VideoSource(tmp_path / "missing.mp4")


def test_dataset_split_carries_labels(tiny_collection):
    root = tiny_collection.root
    src = open_source(f"{root}:test2", objects=["mug", NOCLASS])
    assert isinstance(src, DatasetSource) and src.split == "test2"
    frames = list(src)
    assert {f.object for f in frames} == {"mug", NOCLASS}
    assert all((f.truth is None) == (f.object == NOCLASS) for f in frames)
    assert open_source(root, split="test").split == "test" and open_source(root).split == "test2"
    with pytest.raises(SourceError, match="not one of"):
        open_source(f"{root}:nosuch")
    with pytest.raises(SourceError, match="no such folder"):
        open_source(root / "nowhere")
