"""Result tables like the thesis' figures 4.4–4.9 (SPEC §7), in Markdown and HTML.

Rows are experiments as in ``OUT/experiments.json`` (``setting``, ``object``, ``input``, ``loss``,
``splits`` -> ``{split: {position_cm_mean, orientation_deg_mean, ...}}``, ``mean_pose_baseline``).
Each table holds the mean position error (cm) and orientation error (deg) per split; in a column the
best (lowest) experiment is green, the worst red, averages over subsets blue (HTML; Markdown: bold,
italic, and rows named "average ..."). Reference rows (the mean-pose baseline) are grey and neither
ranked nor averaged.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

SPLITS = ("train", "val", "test", "test2")
NAMES = {
    "mol": "MOL",
    "sol": "SOL",
    "baseline": "Baseline",
    "segmented": "Segmented",
    "pasted": "Pasted",
    "segmented+refined": "Segmented + refined",
    "pasted+refined": "Pasted + refined",
    "mse+mse": "MSE+MSE",
    "mse+quatdif": "MSE+QuatDif",
}
LABEL_COLUMNS = ("setting", "object", "input", "loss")


@dataclass
class Row:
    labels: list[str]
    values: list[float | int | None]
    kind: str = "experiment"  # experiment | average | reference


@dataclass
class Table:
    """``key`` names it in HTML (``id="table-<key>"``); ``highlight`` ranks the experiment rows per column."""

    key: str
    title: str
    label_columns: list[str]
    value_columns: list[str]
    rows: list[Row]
    highlight: bool = True
    note: str = ""
    formats: list[str] = field(default_factory=list)  # per value column, default "{:.2f}"

    def ranks(self) -> list[tuple[int | None, int | None]]:
        """Per value column, the row indices of the best and worst experiment (``None`` when not ranked)."""
        out = []
        for j in range(len(self.value_columns)):
            vals = [(r.values[j], i) for i, r in enumerate(self.rows) if r.kind == "experiment" and _num(r.values[j])]
            if not self.highlight or len(vals) < 2:
                out.append((None, None))
                continue
            out.append((min(vals)[1], max(vals)[1]))
        return out

    def cell(self, j: int, v) -> str:
        if not _num(v):
            return "-"
        fmt = self.formats[j] if j < len(self.formats) else "{:.2f}"
        try:
            return fmt.format(v)
        except ValueError:  # a fraction where a count belongs ("{:d}"): a hand-edited metrics.json
            return f"{v:.2f}"


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def name(value: str) -> str:
    return NAMES.get(value, value)


def split_columns(rows: Sequence[dict], splits: Sequence[str]) -> list[tuple[str, str]]:
    """``(split, metric)`` columns: cm and deg per split, ``test2_bg`` added where a row has it."""
    if "test2" in splits and any("test2_bg" in r.get("splits", {}) for r in rows):
        splits = [*splits, "test2_bg"]
    return [(s, m) for s in splits for m in ("position_cm_mean", "orientation_deg_mean")]


def _values(d: dict, columns: Sequence[tuple[str, str]]) -> list[float | None]:
    return [d.get(s, {}).get(m) for s, m in columns]


def _mean(values: Sequence) -> float | None:
    v = [x for x in values if _num(x)]
    return sum(v) / len(v) if v else None


def results_table(key: str, title: str, rows: Sequence[dict], splits: Sequence[str] = SPLITS) -> Table:
    """One thesis-style table of ``rows`` (finished experiments); averages over every subset that varies."""
    columns = split_columns(rows, splits)
    body = [Row([name(r[c]) for c in LABEL_COLUMNS], _values(r["splits"], columns)) for r in rows]
    averages = []
    if body:
        averages.append(
            Row(
                ["average", "", "", f"{len(body)} experiments"],
                [_mean(c) for c in zip(*(b.values for b in body))],
                "average",
            )
        )
    for col in ("input", "loss", "setting"):
        kinds = list(dict.fromkeys(r[col] for r in rows))
        if len(kinds) < 2:
            continue
        for k in kinds:
            sub = [b for b, r in zip(body, rows) if r[col] == k]
            averages.append(
                Row(
                    ["average", "", "", f"{name(k)} ({len(sub)})"],
                    [_mean(c) for c in zip(*(b.values for b in sub))],
                    "average",
                )
            )
    reference = []
    for obj in dict.fromkeys(r["object"] for r in rows):
        r = next(r for r in rows if r["object"] == obj)
        if r.get("mean_pose_baseline"):
            reference.append(
                Row(["mean-pose baseline", obj, "", ""], _values(r["mean_pose_baseline"], columns), "reference")
            )
    headers = [f"{s} {'cm' if m.startswith('position') else 'deg'}" for s, m in columns]
    return Table(key, title, list(LABEL_COLUMNS), headers, body + averages + reference)


def with_refined(rows: Sequence[dict]) -> list[dict]:
    """The finished rows, and for each refined one (``refined_splits``) a row of input ``<input>+refined``."""
    done = [r for r in rows if r.get("status", "done") == "done" and r.get("splits")]
    refined = [
        {**r, "input": f"{r['input']}+refined", "splits": r["refined_splits"]} for r in done if r.get("refined_splits")
    ]
    return done + refined


def thesis_tables(rows: Sequence[dict]) -> list[Table]:
    """Figures 4.4–4.9: all experiments, Baseline, Segmented (and Pasted when present), MSE+MSE,
    MSE+QuatDif, and test2 only; experiments not finished yet are left out."""
    done = with_refined(rows)
    inputs = list(dict.fromkeys(r["input"] for r in done))
    tables = [results_table("all", f"Mean results of all {len(done)} experiments", done)]
    for inp in inputs:
        sub = [r for r in done if r["input"] == inp]
        tables.append(results_table(inp, f"Mean results of the {len(sub)} {name(inp)} experiments", sub))
    for loss in dict.fromkeys(r["loss"] for r in done):
        sub = [r for r in done if r["loss"] == loss]
        tables.append(results_table(loss, f"Mean results of the {len(sub)} experiments using {name(loss)}", sub))
    tables.append(results_table("test2", f"Mean results on test2 of all {len(done)} experiments", done, ("test2",)))
    return tables


def beats(rows: Sequence[dict], challenger: str = "segmented", against: str = "baseline", split: str = "test2") -> dict:
    """The share of ``split`` metrics (mean position and orientation error) where ``challenger``
    beats ``against`` in the same setting, object and loss (thesis: Segmented beat Baseline on 82.1 %)."""
    index = {(r["setting"], r["object"], r["loss"], r["input"]): r for r in rows if r.get("splits", {}).get(split)}
    per_metric = {"position_cm_mean": [0, 0], "orientation_deg_mean": [0, 0]}
    for (setting, obj, loss, inp), r in index.items():
        other = index.get((setting, obj, loss, against))
        if inp != challenger or other is None:
            continue
        for m in per_metric:
            a, b = r["splits"][split].get(m), other["splits"][split].get(m)
            if _num(a) and _num(b):
                per_metric[m][0] += a < b
                per_metric[m][1] += 1
    wins, total = sum(w for w, _ in per_metric.values()), sum(t for _, t in per_metric.values())
    return {
        "challenger": challenger,
        "against": against,
        "split": split,
        "wins": wins,
        "total": total,
        "share": wins / total if total else None,
        "position": per_metric["position_cm_mean"],
        "orientation": per_metric["orientation_deg_mean"],
    }


def beats_sentence(b: dict) -> str:
    if not b["total"]:
        return f"No {name(b['challenger'])} / {name(b['against'])} pairs with {b['split']} results yet."
    return (
        f"{name(b['challenger'])} beats {name(b['against'])} on {b['wins']} of {b['total']} {b['split']} metrics "
        f"({100 * b['share']:.1f} %): position {b['position'][0]}/{b['position'][1]}, orientation "
        f"{b['orientation'][0]}/{b['orientation'][1]}"
        + (
            " (thesis, Segmented vs Baseline: 82.1 %)."
            if (b["challenger"], b["against"]) == ("segmented", "baseline")
            else "."
        )
    )


# ----------------------------------------------------------------------------- rendering


def to_markdown(t: Table) -> str:
    """A GitHub Markdown table: best per column **bold**, worst *italic*."""
    ranks = t.ranks()
    lines = [
        f"**{t.title}**",
        "",
        "| " + " | ".join(t.label_columns + t.value_columns) + " |",
        "|" + "---|" * len(t.label_columns) + "---:|" * len(t.value_columns),
    ]
    for i, r in enumerate(t.rows):
        cells = []
        for j, v in enumerate(r.values):
            c = t.cell(j, v)
            best, worst = ranks[j]
            cells.append(f"**{c}**" if i == best else f"*{c}*" if i == worst else c)
        labels = [f"*{x}*" if r.kind != "experiment" and x else x for x in r.labels]
        lines.append("| " + " | ".join(labels + cells) + " |")
    if t.note:
        lines += ["", t.note]
    return "\n".join(lines) + "\n"


TABLE_CSS = """
table.results { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 13px; }
table.results th, table.results td { border: 1px solid #ccc; padding: 3px 8px; }
table.results th { background: #f0f0f0; }
table.results td.num { text-align: right; font-variant-numeric: tabular-nums; }
table.results td.best { color: #0a7d00; font-weight: bold; }
table.results td.worst { color: #c40000; font-weight: bold; }
table.results tr.average td { color: #1040d0; }
table.results tr.reference td { color: #777; font-style: italic; }
"""


def to_html(t: Table) -> str:
    """An HTML ``<table id="table-<key>">``: best per column green, worst red, averages blue (``TABLE_CSS``)."""
    ranks = t.ranks()
    e = html.escape
    out = [f'<table class="results" id="table-{e(t.key)}">', f"<caption><b>{e(t.title)}</b></caption>", "<tr>"]
    out += [f"<th>{e(c)}</th>" for c in t.label_columns + t.value_columns] + ["</tr>"]
    for i, r in enumerate(t.rows):
        out.append(f'<tr class="{r.kind}">' + "".join(f"<td>{e(x)}</td>" for x in r.labels))
        for j, v in enumerate(r.values):
            best, worst = ranks[j]
            cls = "num best" if i == best else "num worst" if i == worst else "num"
            out.append(f'<td class="{cls}">{e(t.cell(j, v))}</td>')
        out.append("</tr>")
    out.append("</table>")
    if t.note:
        out.append(f"<p>{e(t.note)}</p>")
    return "\n".join(out)


__all__ = [
    "Table",
    "Row",
    "results_table",
    "thesis_tables",
    "beats",
    "beats_sentence",
    "to_markdown",
    "to_html",
    "TABLE_CSS",
]
