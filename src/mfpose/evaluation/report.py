"""``mfpose report RUN_OR_OUT``: a Markdown and a self-contained HTML report (SPEC §7).

For a grid (``OUT/experiments.json``): the thesis-style tables (:mod:`~mfpose.evaluation.tables`),
the share of test2 metrics where Segmented (and Pasted) beats Baseline, the Labeler's and Segmenter's
IoU with their figures, and each run's error plots. For one pipeline run (``RUN/metrics.json``): its
errors per split next to the mean-pose baseline, the IoUs, the stages, the plots and figures. The HTML
inlines every image as base64, so it is one file to mail or archive; the Markdown links them.
Reads files only: it imports no stage.
"""

from __future__ import annotations

import base64
import html
import os
from dataclasses import dataclass
from pathlib import Path

from mfpose.evaluation.metrics import read_metrics
from mfpose.evaluation.tables import (
    TABLE_CSS,
    Row,
    Table,
    beats,
    beats_sentence,
    thesis_tables,
    to_html,
    to_markdown,
    with_refined,
)
from mfpose.io import read_json_object, write_text

RUN_COLUMNS = (
    "n",
    "position_cm_mean",
    "position_cm_median",
    "orientation_deg_mean",
    "orientation_deg_median",
    "acc_5cm_5deg",
    "acc_10cm_10deg",
)
RUN_HEADERS = [
    "n",
    "cm mean",
    "cm median",
    "deg mean",
    "deg median",
    "5cm/5°",
    "10cm/10°",
    "mean-pose cm",
    "mean-pose deg",
]


class ReportError(ValueError):
    """Nothing to report on; the message names the folder."""


@dataclass
class Block:
    """One piece of a report: ``h1``/``h2``/``p`` (text), ``table``, or ``images`` (``[(path, caption)]``,
    folded when ``fold``)."""

    kind: str
    text: str = ""
    table: Table | None = None
    images: list | None = None
    fold: bool = False


# ----------------------------------------------------------------------------- content


def grid_blocks(out: Path) -> list[Block]:
    s = read_json_object(out / "experiments.json", ReportError)
    rows = s.get("experiments", [])
    cfg = s.get("config", {})
    blocks = [
        Block("h1", f"mfpose results: {out.name}"),
        Block(
            "p",
            f"Grid {s.get('grid', '?')} on {s.get('data', '?')}, profile {cfg.get('profile', '?')}: "
            f"{s.get('done', 0)} of {s.get('total', len(rows))} experiments finished. Errors are means "
            "over each split: position in cm, orientation in degrees. Green: best in its column, red: "
            "worst, blue: averages, grey: the mean-pose baseline (predict the training mean).",
        ),
    ]
    compared = with_refined(rows)
    inputs = {r["input"] for r in compared}
    pairs = (("segmented", "baseline"), ("pasted", "baseline"), ("pasted", "segmented"))
    for challenger, against in (*pairs, ("segmented+refined", "segmented"), ("pasted+refined", "pasted")):
        if {challenger, against} <= inputs:
            blocks.append(Block("p", beats_sentence(beats(compared, challenger, against))))
    if {r["setting"] for r in rows if r["input"] == "baseline"} == {"sol", "mol"}:
        blocks.append(
            Block(
                "p",
                "A Baseline reads no Labeler or Segmenter, so its SOL and MOL rows of an object are "
                "one run (same data, config and seed).",
            )
        )
    blocks += [Block("table", table=t) for t in thesis_tables(rows)]
    groups = sorted({r["group"] for r in rows if r.get("group")})
    if groups:
        blocks.append(Block("h2", "Labeler and Segmenter"))
        blocks.append(Block("table", table=_group_table(out, groups)))
        for g in groups:
            images = _figures(out / g)
            if images:
                blocks.append(Block("images", text=g, images=images))
    timing = _stage_time_table(out)
    if timing is not None:
        blocks += [Block("h2", "Compute"), Block("table", table=timing)]
    runs = list(dict.fromkeys(r["run"] for r in rows if r.get("status") == "done"))
    plots = [(p, run) for run in runs for p in sorted((out / run / "regressor" / "plots").glob("error_histograms.png"))]
    if plots:
        blocks += [
            Block("h2", "Error plots"),
            Block("images", text="error histograms per run", images=plots, fold=True),
        ]
    return blocks


def _group_table(out: Path, groups: list[str]) -> Table:
    rows = []
    for g in groups:
        m = read_metrics(out / g / "metrics.json", ReportError) if (out / g / "metrics.json").is_file() else {}
        seg = m.get("segmenter_iou") or {}
        rows.append(Row([g], [m.get("labeler_iou"), m.get("cam_iou"), seg.get("test"), seg.get("test2")]))
    return Table(
        "groups",
        "Mask IoU against the simulator's masks (Labeler: train split)",
        ["shared stages"],
        ["Labeler IoU", "CAM-only IoU", "Segmenter IoU test", "Segmenter IoU test2"],
        rows,
        highlight=False,
        formats=["{:.3f}"] * 4,
    )


def _stage_time_table(out: Path) -> Table | None:
    """Wall time of the finished stages under ``OUT/runs`` and ``OUT/shared`` (each trained once however
    many experiments share it), per stage and in all; ``None`` before any stage has finished."""
    per_stage: dict[str, list[float]] = {}
    for record in sorted(out.glob("*/*/stages/*.json")):
        if record.parts[-4] not in ("runs", "shared"):
            continue
        try:
            r = read_json_object(record, ReportError)
        except ReportError:  # an unreadable record (writes are atomic, so not a half-written one): skip it
            continue
        if r.get("done") and isinstance(r.get("seconds"), (int, float)):
            per_stage.setdefault(str(r.get("stage", record.stem)), []).append(float(r["seconds"]))
    if not per_stage:
        return None
    order = ["label", "segment", "regress", "evaluate"]  # the pipeline's; stages it does not know go last
    stages = sorted(per_stage, key=lambda st: (order.index(st) if st in order else len(order), st))
    row = lambda label, t, kind="experiment": Row([label], [len(t), sum(t) / len(t), sum(t) / 3600], kind)  # noqa: E731
    rows = [row(st, per_stage[st]) for st in stages] + [row("all stages", sum(per_stage.values(), []), "average")]
    return Table(
        "compute",
        "Wall time of the finished stages (a resumed stage counts its last, finishing session)",
        ["stage"],
        ["finished", "mean s", "hours"],
        rows,
        highlight=False,
        formats=["{:d}", "{:.0f}", "{:.2f}"],
    )


def _figures(folder: Path) -> list[tuple[Path, str]]:
    """The Labeler figures and Segmenter overlays of a shared folder (those the Segmenter writes too)."""
    found = sorted((folder / "figures").glob("*.png")) + sorted((folder / "segmenter" / "overlays").glob("*/*.png"))
    return [
        (p, f"{p.parent.name} {p.stem}" if p.parent.parent.name == "overlays" else p.stem.replace("_", " "))
        for p in found
    ]


def run_blocks(run: Path) -> list[Block]:
    m = read_metrics(run / "metrics.json", ReportError)
    exp = m.get("experiment") or {}
    title = " ".join(str(exp[k]) for k in ("setting", "object", "input", "loss") if exp.get(k)) or run.name
    blocks = [
        Block("h1", f"mfpose run: {title}"),
        Block(
            "p",
            f"{run}; profile {exp.get('profile', (m.get('regressor') or {}).get('profile', '?'))}. Errors per "
            "split next to the mean-pose baseline (predict the training mean pose).",
        ),
    ]
    refined = isinstance(m.get("regressor_splits"), dict)
    tables = [("run", "splits", "Pose errors, refined (mfpose.refine)" if refined else "Pose errors")]
    tables += [("regressor", "regressor_splits", "Pose errors of the Regressor alone")] if refined else []
    for table, key, title in tables:
        rows = []
        for split, s in (m.get(key) or {}).items():  # null: not evaluated yet
            b = (m.get("mean_pose_baseline") or {}).get(split, {})
            values = [s.get(k) for k in RUN_COLUMNS] + [b.get("position_cm_mean"), b.get("orientation_deg_mean")]
            rows.append(Row([split], values))
        formats = ["{:d}"] + ["{:.2f}"] * 8
        blocks.append(
            Block("table", table=Table(table, title, ["split"], RUN_HEADERS, rows, highlight=False, formats=formats))
        )
    lost = (m.get("refine") or {}).get("lost") if isinstance(m.get("refine"), dict) else None
    if isinstance(lost, dict):
        parts = [
            f"{split}: {v['object_frames']:.1%} of object frames"
            + (f", {v['noclass_frames']:.1%} of {v['noclass_n']} noclass frames" if "noclass_frames" in v else "")
            for split, v in lost.items()
            if isinstance(v, dict) and isinstance(v.get("object_frames"), (int, float))
        ]
        ms = m["refine"].get("refine_ms_mean")
        k = (m["refine"].get("config") or {}).get("retrieval") or 0
        speed = f". Refinement {ms:.0f} ms per frame on average" + (f" ({1 + k} starts)." if k else ".") if ms else "."
        blocks.append(
            Block(
                "p",
                "Lost (refined silhouette IoU under the refiner's lost_iou, or no mask): " + "; ".join(parts) + speed,
            )
        )
    iou = [f"{k} {m[k]:.3f}" for k in ("labeler_iou", "cam_iou") if isinstance(m.get(k), (int, float))]
    iou += [
        f"segmenter_iou {s} {v:.3f}" for s, v in (m.get("segmenter_iou") or {}).items() if isinstance(v, (int, float))
    ]
    if iou:
        blocks.append(Block("p", "Mask IoU against the simulator's masks: " + ", ".join(iou) + "."))
    e = (m.get("model") or {}).get("evaluation") if isinstance(m.get("model"), dict) else None
    if isinstance(e, dict) and all(
        isinstance(e.get(k), (int, float)) for k in ("model_to_mesh_mm", "mesh_to_model_mm", "voxel_iou")
    ):
        blocks.append(
            Block(
                "p",
                f"Object model (mfpose model build) against the true surface: model to mesh "
                f"{e['model_to_mesh_mm']:.2f} mm, mesh to model {e['mesh_to_model_mm']:.2f} mm, "
                f"voxel IoU {e['voxel_iou']:.3f}.",
            )
        )
    state = read_json_object(run / "pipeline.json", ReportError) if (run / "pipeline.json").is_file() else {}
    models = [run / "model"] + [Path(s["folder"]) / "model" for s in state.get("stages", []) if s["name"] == "model"]
    images = [(p, "object model: turntable (the true object below)") for p in [f / "turntable.png" for f in models]]
    images = [(p, c) for p, c in images if p.is_file()][:1]
    images += [(p, f"refined outline: {p.stem}") for p in sorted((run / "refine" / "overlays").glob("*.jpg"))]
    folders = [run / "regressor" / "plots", run / "plots"]
    if state.get("stages"):
        blocks.append(
            Block(
                "table",
                table=Table(
                    "stages",
                    "Stages",
                    ["stage", "status", "folder"],
                    ["seconds"],
                    [Row([s["name"], s["status"], s["folder"]], [s["seconds"]]) for s in state["stages"]],
                    highlight=False,
                    formats=["{:.0f}"],
                ),
            )
        )
        folders += [Path(s["folder"]) for s in state["stages"] if s["name"] == "segment"]
    for f in folders:
        if f.name == "plots":
            images += [(p, p.stem.replace("_", " ")) for p in sorted(f.glob("*.png"))]
        else:
            images += _figures(f)
    if images:
        blocks.append(Block("images", text="plots and figures", images=images))
    return blocks


# ----------------------------------------------------------------------------- rendering


def to_markdown_doc(blocks: list[Block], base: Path) -> str:
    out = []
    for b in blocks:
        if b.kind == "h1":
            out.append(f"# {b.text}\n")
        elif b.kind == "h2":
            out.append(f"## {b.text}\n")
        elif b.kind == "p":
            out.append(b.text + "\n")
        elif b.kind == "table":
            out.append(to_markdown(b.table))
        elif b.kind == "images":
            out.append(f"{b.text}:\n\n" + "\n".join(f"![{c}]({os.path.relpath(p, base)})" for p, c in b.images) + "\n")
    return "\n".join(out)


def _data_uri(path: Path) -> str:
    mime = "image/jpeg" if path.suffix.lower() in (".jpg", ".jpeg") else "image/png"
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode()


def to_html_doc(blocks: list[Block]) -> str:
    e = html.escape
    title = next((b.text for b in blocks if b.kind == "h1"), "mfpose report")
    body = []
    for b in blocks:
        if b.kind in ("h1", "h2"):
            body.append(f"<{b.kind}>{e(b.text)}</{b.kind}>")
        elif b.kind == "p":
            body.append(f"<p>{e(b.text)}</p>")
        elif b.kind == "table":
            body.append(to_html(b.table))
        elif b.kind == "images":
            figs = "".join(
                f'<figure><img src="{_data_uri(p)}" alt="{e(c)}"><figcaption>{e(c)}</figcaption></figure>'
                for p, c in b.images
            )
            inner = f'<div class="figures">{figs}</div>'
            body.append(
                f"<details><summary>{e(b.text)}</summary>{inner}</details>"
                if b.fold
                else f"<h3>{e(b.text)}</h3>{inner}"
            )
    css = (
        TABLE_CSS
        + """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1400px; }
.figures { display: flex; flex-wrap: wrap; gap: 12px; }
figure { margin: 0; } figure img { max-width: 640px; border: 1px solid #ddd; }
figcaption { font-size: 12px; color: #555; }
"""
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{css}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def write_report(target: Path | str) -> dict:
    """Write ``report.md`` and ``report.html`` into a grid's ``OUT`` or a run's folder; returns their paths."""
    target = Path(target)
    if (target / "experiments.json").is_file():
        kind, blocks = "grid", grid_blocks(target)
    elif (target / "metrics.json").is_file():
        kind, blocks = "run", run_blocks(target)
    else:
        raise ReportError(f"{target}: neither experiments.json (a grid) nor metrics.json (a run) to report on")
    md, page = target / "report.md", target / "report.html"
    write_text(md, to_markdown_doc(blocks, target))
    write_text(page, to_html_doc(blocks))
    return {"kind": kind, "markdown": md, "html": page, "tables": [b.table.key for b in blocks if b.kind == "table"]}


__all__ = ["write_report", "ReportError", "grid_blocks", "run_blocks"]
