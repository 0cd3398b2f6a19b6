"""Atomic writes and the one-sentence errors of the readers."""

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mfpose.io import (
    atomic_write,
    atomic_writes,
    folder_lock,
    read_json_object,
    write_image,
    write_json,
    write_texts,
)


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = write_json(tmp_path / "metrics.json", {"iou": 0.8})

    def broken(p):
        p.write_text('{"iou": ')  # half written, then the process dies
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, broken)
    assert read_json_object(path) == {"iou": 0.8}
    assert sorted(os.listdir(tmp_path)) == ["metrics.json"]


def test_files_written_together_change_together(tmp_path):
    """A collection's manifests are checked against each other: a failure while writing the last of them
    must not leave the first already replaced (as writing them one by one did)."""
    rounds, frames = tmp_path / "rounds.json", tmp_path / "frames.csv"
    write_texts({rounds: "old rounds", frames: "old frames"})

    def broken(p):
        p.write_text("half")
        raise KeyboardInterrupt  # killed while serialising the large CSV

    with pytest.raises(KeyboardInterrupt):
        atomic_writes({rounds: lambda p: p.write_text("new rounds"), frames: broken})
    assert (rounds.read_text(), frames.read_text()) == ("old rounds", "old frames")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames.csv", "rounds.json"]
    write_texts({rounds: "new rounds", frames: "new frames"})
    assert (rounds.read_text(), frames.read_text()) == ("new rounds", "new frames")


def test_the_next_writer_removes_what_a_killed_write_left(tmp_path):
    """A kill -9 between writing a manifest's temporary and renaming it leaves the temporary; the folder's
    next writer (who holds its lock) removes it, and nothing else (a resumed collection must equal a clean one)."""
    writer = (
        "import time; from mfpose.io import atomic_write\n"
        f"atomic_write({str(tmp_path / 'frames.csv')!r}, lambda p: (p.write_text('half'), time.sleep(60)))"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    proc = subprocess.Popen([sys.executable, "-c", writer], env=env)
    deadline = time.time() + 60
    while not list(tmp_path.glob(".frames.csv.*.tmp.csv")) and time.time() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(list(tmp_path.glob(".frames.csv.*.tmp.csv"))) == 1
    mine = ["notes.tmp.txt", ".frames.csv.bak", "frames.tmp.csv"]  # the user's, however alike
    for name in mine:
        (tmp_path / name).write_text("keep")
    (tmp_path / "images").mkdir()
    with folder_lock(tmp_path):
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([".mfpose.lock", "images", *mine])


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_get_the_permissions_of_a_plain_open(tmp_path, umask):
    old = os.umask(umask)
    try:
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        written = [write_json(tmp_path / "a.json", {}), write_image(tmp_path / "m.png", np.zeros((4, 4), np.uint8))]
    finally:
        os.umask(old)
    for p in written:
        assert stat.S_IMODE(p.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o666 & ~umask


def test_a_bad_json_file_is_named_in_one_sentence(tmp_path):
    (tmp_path / "a.json").write_text("[1, 2]")
    (tmp_path / "b.json").write_text("{oops")
    with pytest.raises(ValueError, match=r"a.json: expected a JSON object$"):
        read_json_object(tmp_path / "a.json")
    with pytest.raises(ValueError, match=r"b.json: not valid JSON"):
        read_json_object(tmp_path / "b.json")
    with pytest.raises(ValueError, match=r"c.json: run `mfpose x` first$"):
        read_json_object(tmp_path / "c.json", missing="run `mfpose x` first")
