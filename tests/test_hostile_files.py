"""Random bytes or a truncation in any one file of a dataset or a run never give a traceback (issue 17):
each command that reads it succeeds or exits non-zero with one ``error:`` sentence."""

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mfpose.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def victims(tiny_collection, tiny_run, tmp_path_factory):
    """``(dataset copy, run copy, {name: (file, commands that read it)})``; every example restores the file."""
    base = tmp_path_factory.mktemp("hostile")
    ds, run = base / "ds", base / "run"
    shutil.copytree(tiny_collection.root, ds)
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns("plots", "predictions.csv"))
    config = (run / "config.json").read_text().replace(str(tiny_collection.root), str(ds))
    (run / "config.json").write_text(config)  # the run's training data is the copy
    frame = tiny_collection.select("test", ["mug"])[0]
    out = str(base / "out")
    validate, show = ["data", "validate", str(ds)], ["data", "show", str(ds), "--out", f"{out}.png", "--n", "4"]
    track = ["track", str(run), f"{ds}:test", "--out", f"{out}.csv", "--max-frames", "2", "--threads", "1"]
    report = ["report", str(run)]
    dataset_readers = [validate, show, track]
    return Victims(
        {
            "frames.csv": (ds / "frames.csv", dataset_readers),
            "rounds.json": (ds / "rounds.json", dataset_readers),
            "dataset.json": (ds / "dataset.json", dataset_readers),
            "truth.csv": (ds / "truth.csv", [validate]),
            "image": (ds / frame.image, dataset_readers),
            "gt mask": (ds / "gt_masks" / frame.image.removeprefix("images/").replace(".jpg", ".png"), [validate]),
            "hand": (ds / "hand" / "mug.ply", [validate, track]),
            "config.json": (run / "config.json", [track, report]),
            "metrics.json": (run / "metrics.json", [track, report]),
            "checkpoint.pt": (run / "checkpoint.pt", [track]),
            "labeler checkpoint.pt": (run / "labeler" / "checkpoint.pt", [track]),
        }
    )


class Victims(dict):
    def __repr__(self) -> str:  # hypothesis prints its arguments
        return "victims"


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2, 300) | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


def _replace_somewhere(doc, data):
    """``doc`` with the value at a random place in it (the whole, or one nested value) replaced."""
    children = list(doc.items()) if isinstance(doc, dict) else list(enumerate(doc)) if isinstance(doc, list) else []
    if not children or not data.draw(st.booleans()):
        return data.draw(JSON_VALUES)
    key, child = data.draw(st.sampled_from(children))
    doc[key] = _replace_somewhere(child, data)
    return doc


def _damaged(original: bytes, data, suffix: str) -> bytes:
    """Random bytes, a truncation or a random stretch over the file; for JSON and CSV also well-formed
    files with a wrong value somewhere (what a hand edit or another tool leaves)."""
    kinds = ["random", "truncate", "overwrite"] + {".json": ["json value"], ".csv": ["csv cell"]}.get(suffix, [])
    how = data.draw(st.sampled_from(kinds))
    if how == "json value":
        return json.dumps(_replace_somewhere(json.loads(original), data)).encode()
    if how == "csv cell":
        rows = [line.split(",") for line in original.decode().splitlines()]
        row = data.draw(st.sampled_from(rows))
        row[data.draw(st.integers(0, len(row) - 1))] = data.draw(st.text(max_size=8))
        return "\n".join(",".join(r) for r in rows).encode()
    if how == "random":
        return data.draw(st.binary(max_size=300))
    cut = data.draw(st.integers(0, max(0, len(original) - 1)))
    if how == "truncate":
        return original[:cut]
    return original[:cut] + data.draw(st.binary(min_size=1, max_size=40)) + original[cut + 40 :]


@pytest.mark.parametrize(
    "name",
    [
        "frames.csv",
        "rounds.json",
        "dataset.json",
        "truth.csv",
        "image",
        "gt mask",
        "hand",
        "config.json",
        "metrics.json",
        "checkpoint.pt",
        "labeler checkpoint.pt",
    ],
)
@settings(
    max_examples=int(__import__("os").environ.get("HOSTILE_EXAMPLES", 3)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
    derandomize="HOSTILE_EXAMPLES" not in __import__("os").environ,
)
@given(data=st.data())
def test_a_damaged_file_gives_one_sentence_not_a_traceback(victims, name, data):
    path, commands = victims[name]
    original = path.read_bytes()
    _check(path, _damaged(original, data, path.suffix), commands)


def _check(path, damaged: bytes, commands) -> None:
    """Write ``damaged`` into ``path``, run ``commands``: each succeeds or says one ``error:`` sentence."""
    original = path.read_bytes()
    path.write_bytes(damaged)
    try:
        for args in commands:
            r = runner.invoke(app, args)
            assert r.exception is None or isinstance(r.exception, SystemExit), (args, repr(r.exception), r.output)
            assert "Traceback" not in r.output, (args, r.output)
            if r.exit_code != 0:
                assert [line.startswith("error:") for line in r.output.splitlines()].count(True) == 1, (args, r.output)
    finally:
        path.write_bytes(original)


@pytest.mark.parametrize(
    ("name", "damaged"),
    [  # the tracebacks the search above found in the readers
        ("rounds.json", b'{"rounds": [{"object": [], "round": 1}]}'),
        ("rounds.json", b'{"rounds": null}'),
        ("rounds.json", b'{"rounds": [{"object": "mug", "round": Infinity}]}'),
        ("dataset.json", b'{"classes": ["noclass", "mug"], "image_size": [48, 85], "camera": {"K": []}}'),
        ("dataset.json", b'{"classes": ["noclass", "mug"], "image_size": "48x85"}'),
        ("metrics.json", b'{"splits": null}'),
        ("metrics.json", b'{"splits": {"test": {"n": 2.5}}, "regressor": []}'),
        ("frames.csv", b"frame_id,image\x00\n"),
        ("config.json", b"[]"),
    ],
)
def test_known_damage_gives_one_sentence(victims, name, damaged):
    path, commands = victims[name]
    _check(path, damaged, commands)
