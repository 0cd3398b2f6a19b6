import json

import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.tracker.bench import bench, matmul_ceiling

TINY = dict(image_size=(48, 85), threads=1, warmup=0, repeats=1, matmul_n=128)


def test_cli_bench_writes_the_json_document(tmp_path):
    out = tmp_path / "bench.json"
    r = CliRunner().invoke(
        app,
        [
            "bench",
            "--image-size",
            "48x85",
            "--configs",
            "fast,paste",
            "--threads",
            "1",
            "--warmup",
            "0",
            "--repeats",
            "1",
            "--matmul-size",
            "128",
            "--no-export",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert (
        set(doc["configs"]) == {"fast", "paste"} and doc["matmul_gflops_ceiling"] > 0 and doc["image_size"] == [48, 85]
    )
    fast, paste = doc["configs"]["fast"], doc["configs"]["paste"]
    assert (
        set(fast["latency_ms"]) == {"preprocess", "segment", "regress", "filter", "total"}
        and "segment" not in paste["latency_ms"]
    )
    for c in (fast, paste):
        assert c["fps"] > 0 and c["gflops"] > 0 and c["weights"] == "random"
        assert c["achieved_gflops_per_s"] == pytest.approx(c["gflops"] * c["fps"])
    assert fast["gflops"] > paste["gflops"]  # the Segmenter costs FLOPs
    assert "random weights" in r.output and "matmul ceiling" in r.output


@pytest.mark.slow
def test_bench_times_the_exported_runtime_too():
    doc = bench(configs=["paste"], **TINY)
    assert set(doc["configs"]) == {"paste", "paste_onnx"} and doc["configs"]["paste_onnx"]["runtime"] == "onnxruntime"
    assert doc["configs"]["paste_onnx"]["gflops"] == doc["configs"]["paste"]["gflops"]


def test_matmul_ceiling_is_a_rate():
    assert 0.01 < matmul_ceiling(64, repeats=2) < 1e5


def test_the_refine_config_adds_refinement_to_the_fast_tracker():
    doc = bench(configs=["refine"], export=False, **TINY)
    ms = doc["configs"]["refine"]["latency_ms"]
    assert {"segment", "regress", "refine", "refine_redetect"} <= set(ms) and ms["refine_redetect"] > ms["refine"] > 0
    parts = sum(ms[s] for s in ("preprocess", "segment", "regress", "refine", "filter"))
    assert ms["total"] >= parts - 1e-6 and doc["configs"]["refine"]["fps"] == pytest.approx(1000 / ms["total"])


def test_the_library_config_runs_only_the_present_objects_heads():
    r = bench(configs=["library"], export=False, **TINY)["configs"]["library"]
    sizes = r["by_size"]
    assert {"1_known_1_present", "5_known_1_present", "5_known_0_present", "5_known_2_present"} <= set(sizes)
    assert set(sizes["5_known_1_present"]["latency_ms"]) == {"presence", "object0", "total"}
    assert set(sizes["5_known_0_present"]["latency_ms"]) == {"presence", "total"}  # nothing present: one base pass
    assert set(sizes["5_known_2_present"]["latency_ms"]) == {"presence", "object0", "object1", "total"}
    assert r["fps"] == sizes["5_known_1_present"]["fps"] and r["fps_5_known_vs_1"] > 0
