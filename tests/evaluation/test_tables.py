import numpy as np
import pytest

from mfpose.evaluation.tables import beats, results_table, thesis_tables, to_html, to_markdown

SPLITS = ("train", "val", "test", "test2")


def test_thesis_tables_are_figures_4_4_to_4_9(grid_rows):
    tables = thesis_tables(grid_rows)
    assert [t.key for t in tables] == ["all", "baseline", "segmented", "mse+mse", "mse+quatdif", "test2"]
    experiments = {t.key: sum(r.kind == "experiment" for r in t.rows) for t in tables}
    assert experiments == {"all": 28, "baseline": 14, "segmented": 14, "mse+mse": 14, "mse+quatdif": 14, "test2": 28}
    all_ = tables[0]
    assert all_.value_columns == [f"{s} {m}" for s in SPLITS for m in ("cm", "deg")]
    assert tables[-1].value_columns == ["test2 cm", "test2 deg"]
    # averages: overall, per input, per loss, per setting; one mean-pose reference row per object
    labels = [r.labels[3] for r in all_.rows if r.kind == "average"]
    assert labels == [
        "28 experiments",
        "Baseline (14)",
        "Segmented (14)",
        "MSE+MSE (14)",
        "MSE+QuatDif (14)",
        "MOL (16)",
        "SOL (12)",
    ]
    assert sum(r.kind == "reference" for r in all_.rows) == 4
    exp = [r for r in all_.rows if r.kind == "experiment"]
    avg = next(r for r in all_.rows if r.kind == "average")
    assert avg.values[0] == pytest.approx(np.mean([r.values[0] for r in exp]))


def test_best_is_the_lowest_and_worst_the_highest_experiment_per_column(grid_rows):
    rows = grid_rows[:4]
    rows[2]["splits"]["test"]["position_cm_mean"] = 0.5
    rows[3]["splits"]["test"]["position_cm_mean"] = 99.0
    t = results_table("x", "x", rows)
    col = t.value_columns.index("test cm")
    best, worst = t.ranks()[col]
    assert (best, worst) == (2, 3)
    html = to_html(t)
    assert html.count('class="num best"') == len(t.value_columns) and html.count('class="num worst"') == len(
        t.value_columns
    )
    assert 'id="table-x"' in html and '<tr class="average">' in html and '<tr class="reference">' in html
    md = to_markdown(t)
    assert "**0.50**" in md and "*99.00*" in md and md.count("\n| ") == len(t.rows) + 1


def test_share_of_test2_metrics_where_segmented_beats_baseline(grid_rows):
    rows = grid_rows
    b = beats(rows)
    assert (b["wins"], b["total"], b["share"]) == (28, 28, 1.0)
    for r in rows:  # Segmented worse on test2 orientation for every SOL row: 6 of 28 metrics lost
        if r["input"] == "segmented" and r["setting"] == "sol":
            r["splits"]["test2"]["orientation_deg_mean"] = 1e3
    b = beats(rows)
    assert (b["wins"], b["position"], b["orientation"]) == (22, [14, 14], [8, 14])
    assert beats(rows, "pasted")["total"] == 0


def test_refined_rows_become_a_segmented_plus_refined_input(grid_rows):
    rows = grid_rows
    for r in rows:  # refinement halves every SOL Segmented row's errors
        if r["input"] == "segmented" and r["setting"] == "sol":
            r["refined_splits"] = {
                s: {k: v / 2 if k != "n" else v for k, v in m.items()} for s, m in r["splits"].items()
            }
    tables = thesis_tables(rows)
    assert [t.key for t in tables][:4] == ["all", "baseline", "segmented", "segmented+refined"]
    refined = tables[3]
    assert sum(r.kind == "experiment" for r in refined.rows) == 6 and "Segmented + refined" in refined.title
    from mfpose.evaluation.tables import with_refined

    b = beats(with_refined(rows), "segmented+refined", "segmented")
    assert (b["wins"], b["total"]) == (12, 12)
