"""Where a run's stages live: the layout that the pipeline writes and the tracker reads (SPEC §1, §7).

A pipeline run keeps its Labeler and Segmenter in a shared group folder, ``SHARED/sol-<object>/`` or
``SHARED/mol/``, named in ``RUN/config.json``; a run of ``mfpose label`` / ``segment`` keeps them in
``RUN/`` itself.
"""

from __future__ import annotations

from pathlib import Path

from mfpose.io import read_json_object


class RunFolderError(ValueError):
    """A run folder whose record cannot be read; the message names the file."""


def group_name(setting: str, obj: str) -> str:
    """The shared folder of the Labeler and Segmenter: ``sol-<object>`` or ``mol``."""
    return "mol" if setting == "mol" else f"sol-{obj}"


def stage_folder(run: Path | str) -> Path:
    """The folder holding a run's ``labeler/`` and ``segmenter/``: the shared group of a pipeline run
    (read from ``RUN/config.json``), else ``RUN`` itself (a run of ``mfpose label`` / ``segment``)."""
    run = Path(run)
    record = run / "config.json"
    if (run / "segmenter").is_dir() or (run / "labeler").is_dir() or not record.is_file():
        return run
    doc = read_json_object(record, RunFolderError)
    cfg, shared = doc.get("pipeline"), doc.get("shared")
    if not isinstance(cfg, dict) or not shared or cfg.get("input") == "baseline" or not cfg.get("object"):
        return run
    return Path(shared) / group_name(cfg.get("setting", "sol"), cfg["object"])


__all__ = ["RunFolderError", "group_name", "stage_folder"]
