"""BOP's pose metrics on an imported BOP dataset, for mfpose's poses and a BOP results file side by side.

A BOP results CSV (https://bop.felk.cvut.cz/challenges, "results format") has one row per estimate:
``scene_id, im_id, obj_id, score, R, t, time`` with ``R`` the 3x3 model-to-camera rotation, row-major,
space-separated, and ``t`` in millimetres. When a file has several estimates of one object in one image,
the highest-scoring one counts (single-instance evaluation). The metrics, per frame: BOP's ``re`` (deg)
and ``te`` (cm) of :mod:`mfpose.evaluation.metrics`, ADD (ADD-S for an object with symmetries in its
``models_info.json``), and per split their mean and median, the fraction with ADD(-S) under 10 % of the
diameter, and 5 cm / 5°. Both methods are scored on exactly the frames both have a pose for; frames the
compared file lacks are counted. Each mean and median carries its 95 % bootstrap interval over the frames, and each
of mfpose's methods its paired difference from the compared file (the same frames drawn for both): on 20 frames a
median moves by centimetres with the frames drawn, and only an interval that excludes 0 says which method is better.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from mfpose.data.dataset import Dataset
from mfpose.data.importers import ImporterError
from mfpose.data.importers.bop import load_model_points
from mfpose.evaluation.metrics import add_accuracy, add_metric, adds_metric, bootstrap_interval, re, te
from mfpose.geometry import matrix_to_quat, quat_to_matrix

BOP_COLUMNS = ("scene_id", "im_id", "obj_id", "score", "R", "t")
STATISTICS = {"mean": np.mean, "median": np.median}


def read_bop_results(path: Path | str) -> dict[tuple[int, int, int], np.ndarray]:
    """``{(scene_id, im_id, obj_id): pose (7,)}`` (metres, xyzw) of a BOP results CSV, the highest-scoring
    estimate of each; :class:`ImporterError` naming the file and row otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ImporterError(f"{path}: no such BOP results file")
    best: dict[tuple[int, int, int], tuple[float, np.ndarray]] = {}
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in BOP_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ImporterError(
                f"{path}: not a BOP results CSV (no column {missing[0]!r}; needs {', '.join(BOP_COLUMNS)})"
            )
        for n, row in enumerate(reader, start=2):
            try:
                key = (int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"]))
                score = float(row["score"])
                R = np.array(row["R"].split(), float).reshape(3, 3)
                t = np.array(row["t"].split(), float).reshape(3) / 1000.0
            except (TypeError, ValueError):
                raise ImporterError(
                    f"{path} line {n}: R must be 9 numbers, t 3, ids integers and score a number"
                ) from None
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
                raise ImporterError(f"{path} line {n}: R or t is not finite")
            U, _, Vt = np.linalg.svd(R)
            if np.linalg.det(U @ Vt) < 0:
                raise ImporterError(f"{path} line {n}: R is a reflection, not a rotation")
            if key not in best or score > best[key][0]:
                best[key] = (score, np.concatenate([t, matrix_to_quat(U @ Vt)]))
    return {k: v for k, (_, v) in best.items()}


def bop_frame_ids(root: Path | str) -> dict[str, tuple[int, int, int]]:
    """``{frame_id: (scene_id, im_id, obj_id)}`` of a dataset written by ``mfpose import bop``."""
    return _gt_info(root)[0]


def _gt_info(root: Path | str) -> tuple[dict[str, tuple[int, int, int]], dict[str, float]]:
    """:func:`bop_frame_ids` and ``{frame_id: visib_fract}`` from one read of the import's ``bop_gt_info.csv``."""
    root = Path(root)
    path = root / "bop_gt_info.csv"
    info = json.loads((root / "dataset.json").read_text())
    if info.get("source") != "bop" or not path.is_file():
        raise ImporterError(
            f"{root}: not a dataset from `mfpose import bop` (no bop_gt_info.csv); BOP metrics need one"
        )
    obj_id = int(info["bop"]["obj_id"])
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    ids = {r["frame_id"]: (int(r["scene"]), int(r["im_id"]), obj_id) for r in rows}
    return ids, {r["frame_id"]: float(r["visib_fract"]) for r in rows if r.get("visib_fract")}


def pose_errors(pred: np.ndarray, true: np.ndarray, points: np.ndarray, symmetric: bool) -> dict[str, np.ndarray]:
    """Per pose ``(N, 7)``: ``re_deg``, ``te_cm`` and ``add_m`` (ADD-S when ``symmetric``)."""
    pred, true = np.atleast_2d(pred), np.atleast_2d(true)
    add = (adds_metric if symmetric else add_metric)(pred, true, points)
    return {
        "re_deg": np.atleast_1d(re(quat_to_matrix(pred[:, 3:]), quat_to_matrix(true[:, 3:]))),
        "te_cm": np.atleast_1d(te(pred[:, :3], true[:, :3])) * 100.0,
        "add_m": np.atleast_1d(add),
    }


def summarise(errors: dict[str, np.ndarray], diameter: float) -> dict:
    """Means and medians (each with its 95 % bootstrap interval over the frames, ``*_ci95``), ADD(-S) under 10 %
    of ``diameter`` (m) and 5 cm / 5° of :func:`pose_errors`."""
    r, t = errors["re_deg"], errors["te_cm"]
    out = {"n": len(r)}
    for name, values in (("te_cm", t), ("re_deg", r)):
        for stat, reduce in STATISTICS.items():
            out[f"{name}_{stat}"] = float(reduce(values))
            out[f"{name}_{stat}_ci95"] = list(bootstrap_interval(values, reduce))
    return {
        **out,
        "add_10": add_accuracy(errors["add_m"], diameter),
        "acc_5cm_5deg": float(np.mean((t <= 5) & (r <= 5))),
    }


def paired_differences(errors: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> dict:
    """A method's mean and median ``te`` / ``re`` less ``other``'s on the same frames, each with the 95 % interval
    of the paired bootstrap (the same frames drawn for both): ``{"te_cm_median_diff": d, "te_cm_median_diff_ci95":
    [lo, hi], ...}``. An interval below 0 says the method is better on such frames; one holding 0 says 20 frames
    cannot tell."""
    out = {}
    for name in ("te_cm", "re_deg"):
        for stat, reduce in STATISTICS.items():
            out[f"{name}_{stat}_diff"] = float(reduce(errors[name]) - reduce(other[name]))
            out[f"{name}_{stat}_diff_ci95"] = list(bootstrap_interval(errors[name], reduce, paired=other[name]))
    return out


def worst_frames(frame_ids: list[str], errors: dict[str, np.ndarray], visible: dict[str, float], k: int = 3) -> dict:
    """The ``k`` frames with the largest ``te_cm`` and the largest ``re_deg``, each with its error, its share of the
    split's sum (on 20 frames one wrong turn can carry a third of the mean) and its ``visib_fract`` (``None`` when
    unknown): ``{"te_cm": [{"frame_id", "value", "share", "visib_fract"}, ...], "re_deg": [...]}``."""
    out = {}
    for name in ("te_cm", "re_deg"):
        values, total = errors[name], float(errors[name].sum())
        out[name] = [
            {
                "frame_id": frame_ids[i],
                "value": float(values[i]),
                "share": float(values[i] / total) if total > 0 else 0.0,
                "visib_fract": visible.get(frame_ids[i]),
            }
            for i in np.argsort(-values, kind="stable")[:k]
        ]
    return out


def read_predictions(path: Path | str, prefix: str) -> tuple[dict[str, np.ndarray], dict[str, list[str]]]:
    """``({frame_id: pose}, {split: [frame_id]})`` of an mfpose ``predictions.csv``, the poses from the
    ``<prefix>_x .. <prefix>_qw`` columns (``pred``: a Regressor's; ``refined``, ``regressor``: a refine stage's)."""
    path = Path(path)
    if not path.is_file():
        raise ImporterError(f"{path}: no predictions; evaluate the run first")
    cols = [f"{prefix}_{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    poses, splits = {}, {}
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if not set(cols + ["frame_id", "split"]) <= set(reader.fieldnames or []):
            raise ImporterError(f"{path}: not an mfpose predictions.csv with {prefix}_* columns")
        for n, row in enumerate(reader, start=2):
            try:
                poses[row["frame_id"]] = np.array([float(row[c]) for c in cols])
            except ValueError:
                raise ImporterError(f"{path} line {n}: a pose value is not a number") from None
            splits.setdefault(row["split"], []).append(row["frame_id"])
    return poses, splits


def object_metric_info(ds: Dataset, name: str) -> tuple[np.ndarray, float, bool]:
    """The model points (m), diameter (m) and symmetry of ``name`` in an import with ``--models``."""
    obj = (ds.info.get("objects") or {}).get(name, {})
    if "diameter" not in obj:
        raise ImporterError(f"{ds.root / 'dataset.json'}: {name} has no diameter; import with --models for BOP metrics")
    return load_model_points(ds.root, name), float(obj["diameter"]), bool(obj.get("symmetric", False))


def compare_bop(
    ds: Dataset, methods: dict[str, dict[str, np.ndarray]], splits: dict[str, list[str]], compare: Path | None = None
) -> dict:
    """BOP metrics per split of each of ``methods`` (``{name: {frame_id: pose}}``) and of the ``compare``
    file, on the frames of ``splits`` (``{split: [frame_id]}``) that every method and the file have.

    Returns ``{"splits": {split: {"n", "missing": {method: count}, method: summary, ..., "worst": {method:
    worst_frames}, "paired": {method: paired_differences}}}, "compare": path}`` (``worst`` and ``paired`` for
    ``methods``, not the file; ``paired`` only with ``compare``).
    """
    ids, visible = _gt_info(ds.root)
    frames = {f.frame_id: f for f in ds.frames}
    name = next(iter(frames.values())).object
    points, diameter, symmetric = object_metric_info(ds, name)
    methods, peer = dict(methods), None
    if compare is not None:
        results = read_bop_results(compare)
        peer = Path(compare).stem
        methods[peer] = {fid: results[k] for fid, k in ids.items() if k in results}
    out: dict = {"splits": {}, "compare": str(compare) if compare else None, "symmetric": symmetric}
    for split, fids in splits.items():
        fids = [f for f in fids if f in frames and f in ids]
        common = [f for f in fids if all(f in m for m in methods.values())]
        entry: dict = {"n": len(common), "missing": {k: sum(f not in m for f in fids) for k, m in methods.items()}}
        if common:
            true = np.stack([frames[f].pose for f in common])
            errors = {
                k: pose_errors(np.stack([m[f] for f in common]), true, points, symmetric) for k, m in methods.items()
            }
            for k, e in errors.items():
                entry[k] = summarise(e, diameter)
            entry["worst"] = {k: worst_frames(common, e, visible) for k, e in errors.items() if k != peer}
            if peer is not None:  # each of mfpose's methods less the compared file, frame by frame
                entry["paired"] = {
                    k: {"against": peer, **paired_differences(e, errors[peer])} for k, e in errors.items() if k != peer
                }
        out["splits"][split] = entry
    return out


__all__ = [
    "read_predictions",
    "read_bop_results",
    "bop_frame_ids",
    "pose_errors",
    "summarise",
    "paired_differences",
    "worst_frames",
    "compare_bop",
    "object_metric_info",
]
