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
