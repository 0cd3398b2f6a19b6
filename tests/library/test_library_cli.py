import csv
import json

from typer.testing import CliRunner

from mfpose.cli import app

runner = CliRunner(env={"COLUMNS": "240"})


def test_add_list_track_evaluate_remove(object_runs, tiny_collection, multi_collection, tmp_path):
    lib = tmp_path / "lib"
    for obj in ("mug", "remote"):
        r = runner.invoke(
            app, ["library", "add", str(lib), str(object_runs[obj]), "--profile", "tiny", "--threads", "1"]
        )
        assert r.exit_code == 0, r.output
        assert f"{obj}: added" in r.output
    r = runner.invoke(app, ["library", "list", str(lib)])
    assert r.exit_code == 0 and "efficientnet_lite0 cut at stride16" in r.output and "remote" in r.output
    out = tmp_path / "poses.csv"
    r = runner.invoke(app, ["track", str(lib), f"{tiny_collection.root}:test", "--out", str(out), "--threads", "1"])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(out.open()))
    assert rows and {row["object"] for row in rows} <= {"mug", "remote"} and "presence" in rows[0]
    summary = json.loads((tmp_path / "poses.summary.json").read_text())
    assert summary["frames"] == len(tiny_collection.select("test")) and set(summary["per_object"]) == {"mug", "remote"}
    _ros_bag_of_a_library(lib, tiny_collection, tmp_path)
    r = runner.invoke(
        app,
        [
            "library",
            "evaluate",
            str(lib),
            str(multi_collection.root),
            "--out",
            str(tmp_path / "ev"),
            "--max-frames",
            "6",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "held: library / alone" in r.output and (tmp_path / "ev" / "library_eval.json").is_file()
    r = runner.invoke(app, ["library", "remove", str(lib), "remote"])
    assert r.exit_code == 0 and "removed remote" in r.output
    assert json.loads((lib / "library.json").read_text())["objects"].keys() == {"mug"}


def _ros_bag_of_a_library(lib, tiny_collection, tmp_path):
    """Every object's topics under /mfpose/<name>/: a pose where the CSV has a row, a lost flag every frame."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out, bag = tmp_path / "ros.csv", tmp_path / "bag"
    args = ["track", str(lib), f"{tiny_collection.root}:test", "--out", str(out), "--threads", "1", "--max-frames", "8"]
    r = runner.invoke(app, [*args, "--ros-bag", str(bag)])
    assert r.exit_code == 0, r.output
    seen = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            seen.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    rows = list(csv.DictReader(out.open()))
    for name in ("mug", "remote"):
        found = sum(row["object"] == name for row in rows)
        assert len(seen.get(f"/mfpose/{name}/pose", [])) == found
        lost = [m.data for m in seen[f"/mfpose/{name}/lost"]]
        assert len(lost) == 8 and sum(not x for x in lost) == found  # not lost exactly where found
    assert {m.transforms[0].child_frame_id for m in seen.get("/tf", [])} <= {"mug", "remote"}
    assert len(seen["/mfpose/overlay/compressed"]) == 8 and len(seen["/tf_static"]) == 1
    assert rows, "nothing found on 8 frames: the bag's poses are untested"
    r = runner.invoke(app, [*args, "--ros-bag", str(bag)])
    assert r.exit_code == 1 and "exists already" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, [*args, "--rerun-save", str(tmp_path / "t.rrd")])
    assert r.exit_code == 1 and "Rerun and exports are per run" in r.output


def test_bad_input_gets_one_sentence(object_runs, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "photo.jpg").write_bytes(b"not ours")
    r = runner.invoke(app, ["library", "add", str(tmp_path / "mine"), str(object_runs["mug"]), "--profile", "tiny"])
    assert r.exit_code == 1 and "is not a library" in r.output and "Traceback" not in r.output
    assert (tmp_path / "mine" / "photo.jpg").read_bytes() == b"not ours"
    r = runner.invoke(app, ["library", "list", str(tmp_path / "nothing")])
    assert r.exit_code == 1 and "not an object library" in r.output
    r = runner.invoke(app, ["library", "add", str(tmp_path / "lib"), str(tmp_path / "no_run"), "--profile", "tiny"])
    assert r.exit_code == 1 and "no such run folder" in r.output
    r = runner.invoke(app, ["library", "add", str(tmp_path / "lib"), str(object_runs["mug"]), "--name", "../x"])
    assert r.exit_code == 1 and "is not an object name" in r.output and not (tmp_path / "x").exists()
