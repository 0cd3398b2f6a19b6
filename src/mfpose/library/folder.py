"""An object library on disk: one shared frozen base, per-object heads added and removed one at a time.

Layout::

    LIB/library.json                  format, the shared base's identity, the objects and when they came
    LIB/objects/<name>/regressor/     the object's Regressor siblings (checkpoint.pt, config.json)
    LIB/objects/<name>/segmenter/     its Segmenter (the region of the object in a frame)
    LIB/objects/<name>/model/         its self-built object model, when the run has one
    LIB/objects/<name>/presence.pt    its presence unit on the shared base (:mod:`mfpose.library.presence`)
    LIB/objects/<name>/card.json      what it is: when learnt, from which run and data, its metrics

The base is the Regressor's frozen pretrained backbone; its identity is its name, cut, input size and a
hash of its weights. An object whose Regressor reads another base is refused by name. Adding an object
writes only its own folder (built aside, then renamed into place) and ``library.json``: the other
objects' files never change. Python::

    >>> lib = Library.open("lib", create=True)          # doctest: +SKIP
    >>> lib.add("runs/sol-mug")                          # doctest: +SKIP
    >>> lib.names                                        # doctest: +SKIP
    ['mug']
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from mfpose.config import LibraryConfig
from mfpose.io import folder_lock, load_torch_file, read_json_object, write_json
from mfpose.library.presence import (
    VISIBLE_FRACTION,
    PresenceHeads,
    PresenceUnit,
    cell_coverage,
    feature_maps,
    fit_presence_map,
    presence_scores,
)

FORMAT, VERSION = "mfpose-library", 2  # 2: presence units read the feature map cell by cell
LIBRARY_FILE = "library.json"
PRESENCE_FILE = "presence.pt"
CARD_FILE = "card.json"
STAGE_FILES = {
    "regressor": ("checkpoint.pt", "config.json", "train_log.json"),
    "segmenter": ("checkpoint.pt", "config.json"),
}


class LibraryError(ValueError):
    """A library or run that cannot be used; the message names the folder and the problem."""


@dataclass(frozen=True)
class BaseIdentity:
    """What makes two objects' heads readable from one base pass: network, cut, input size, weights."""

    name: str
    end: str
    input_size: tuple[int, int]
    weights_sha256: str
    weights: str

    def describe(self) -> str:
        h, w = self.input_size
        return f"{self.name} cut at {self.end} on {h}x{w} images (weights {self.weights_sha256[:12]}, {self.weights})"

    def to_json(self) -> dict:
        return {**asdict(self), "input_size": list(self.input_size)}

    @classmethod
    def from_json(cls, d: dict) -> BaseIdentity:
        return cls(d["name"], d["end"], tuple(d["input_size"]), d["weights_sha256"], d.get("weights", ""))

    def same_network(self, other: BaseIdentity) -> bool:
        return (self.name, self.end, self.input_size, self.weights_sha256) == (
            other.name,
            other.end,
            other.input_size,
            other.weights_sha256,
        )


def weights_hash(module: torch.nn.Module) -> str:
    """SHA-256 of a module's state dict (names, dtypes, shapes and values, in order)."""
    h = hashlib.sha256()
    for key, t in module.state_dict().items():
        t = t.detach().cpu().contiguous()
        h.update(f"{key}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()


def base_identity(base: torch.nn.Module, input_size: tuple[int, int]) -> BaseIdentity:
    return BaseIdentity(
        getattr(base, "name", type(base).__name__),
        str(getattr(base, "end", "")),
        (int(input_size[0]), int(input_size[1])),
        weights_hash(base),
        str(getattr(base, "weights", "")),
    )


def valid_name(name: str) -> bool:
    """Object names become folders: letters, digits, ``_`` and ``-``, not ``noclass``."""
    return bool(name) and name != "noclass" and all(c.isalnum() or c in "_-" for c in name)


class Library:
    """A library folder (:meth:`open`); :meth:`add`, :meth:`remove`, :attr:`names`, :meth:`card`."""

    def __init__(self, root: Path, info: dict):
        self.root, self.info = Path(root), info

    @classmethod
    def open(cls, root: Path | str, create: bool = False) -> Library:
        """The library at ``root``; with ``create``, a new empty one where there is nothing yet."""
        root = Path(root)
        path = root / LIBRARY_FILE
        if not path.is_file():
            if not create:
                raise LibraryError(
                    f"{root}: not an object library (no {LIBRARY_FILE}); create one with `mfpose library add`"
                )
            if root.exists() and any(p.name != ".mfpose.lock" for p in root.iterdir()):
                raise LibraryError(f"{root}: the folder exists and is not a library; give a new or empty folder")
            return cls(root, {"format": FORMAT, "version": VERSION, "base": None, "objects": {}})
        info = read_json_object(path, LibraryError)
        if info.get("format") != FORMAT or not isinstance(info.get("objects"), dict):
            raise LibraryError(f"{path}: not an mfpose library file (format {info.get('format')!r})")
        if int(info.get("version", 0)) > VERSION:
            raise LibraryError(f"{path}: library version {info['version']} is newer than this mfpose reads ({VERSION})")
        if int(info.get("version", 0)) < VERSION:
            raise LibraryError(
                f"{path}: a library of an older mfpose (version {info.get('version')}), whose presence heads read "
                f"pooled features; add its objects to a new library"
            )
        return cls(root, info)

    @property
    def names(self) -> list[str]:
        return list(self.info["objects"])

    @property
    def base(self) -> BaseIdentity | None:
        return None if self.info.get("base") is None else BaseIdentity.from_json(self.info["base"])

    def folder(self, name: str) -> Path:
        if name not in self.info["objects"]:
            known = ", ".join(self.names) or "none"
            raise LibraryError(f"{self.root}: no object {name!r} in the library (it holds {known})")
        return self.root / "objects" / name

    def card(self, name: str) -> dict:
        return read_json_object(self.folder(name) / CARD_FILE, LibraryError)

    def presence_heads(self, names: list[str] | None = None) -> PresenceHeads:
        """The presence units of ``names`` (default: every object), stacked into one layer."""
        names = self.names if names is None else names
        units = []
        for name in names:
            path = self.folder(name) / PRESENCE_FILE
            state = load_torch_file(path, LibraryError, "missing", "not a presence head")
            if not isinstance(state, dict) or not all(k in state for k in ("weight", "bias", "scale", "offset")):
                raise LibraryError(f"{path}: not a presence head (no weight, bias, scale and offset)")
            units.append(PresenceUnit(state["weight"], state["bias"], state["scale"], state["offset"]))
        if len({tuple(u.weight.shape) for u in units}) > 1:
            raise LibraryError(f"{self.root}: the objects' presence heads read features of different sizes")
        return PresenceHeads(names, units)

    def add(
        self,
        run: Path | str,
        name: str | None = None,
        data: Path | str | None = None,
        cfg: LibraryConfig | None = None,
        log: Callable[[str], None] = print,
    ) -> dict:
        """Add the object of a run (its Regressor, Segmenter, model) and train its presence unit; returns its card.

        ``name`` defaults to the run's object; ``data`` to the dataset the Regressor was trained on.
        """
        cfg = cfg or LibraryConfig()
        run = Path(run)
        t0 = time.perf_counter()
        source = _run_parts(run)
        name = name or source["object"]
        if not valid_name(name):
            raise LibraryError(f"{name!r} is not an object name (letters, digits, _ and -; not noclass)")
        with folder_lock(self.root):
            if name in self.info["objects"]:
                raise LibraryError(
                    f"{self.root}: the library already holds {name!r}; remove it first or add it as --name"
                )
            ds = _dataset(data or source["data"], run)
            identity = base_identity(source["model"].base, _input_size(ds, source))
            if self.base is not None and not self.base.same_network(identity):
                raise LibraryError(
                    f"{run}: its Regressor reads {identity.describe()}, but the library's heads read "
                    f"{self.base.describe()}; train it on the library's base"
                )
            log(f"{name}: presence head on {identity.describe()}")
            base, obj, size = source["model"].base, source["object"], identity.input_size
            if source["masks"] is None:
                raise LibraryError(
                    f"{run}: no Labeler masks (masks/); the presence head learns where the {obj} is from them"
                )
            frames = _presence_frames(ds, obj, cfg.splits, cfg.max_frames)
            maps, coverage = _frame_maps(ds, frames, obj, base, size, source["masks"])
            if cfg.paste_backgrounds:
                pasted, pasted_coverage = _pasted_maps(ds, obj, base, size, source["masks"], cfg)
                maps, coverage = torch.cat([maps, pasted]), torch.cat([coverage, pasted_coverage])
            try:
                unit = fit_presence_map(maps, coverage, cfg.l2, cfg.steps, seed=cfg.seed)
            except ValueError as e:
                raise LibraryError(f"{run}: {e}") from None
            shown = coverage.flatten(1).mean(1)
            decided = (shown >= VISIBLE_FRACTION) | (shown <= 0)
            fit = presence_scores(
                unit.probability(maps[decided]).numpy(), (shown[decided] > 0).numpy(), cfg.presence_threshold
            )
            del maps, coverage
            try:  # the dataset's test frames, which it did not learn from: does the object's frame show it
                frames = _presence_frames(ds, obj, ("test",), cfg.max_frames)
                fit["test"] = presence_scores(
                    unit.probability(_frame_maps(ds, frames, obj, base, size)[0]).numpy(),
                    np.array([f.object == obj for f in frames]),
                    cfg.presence_threshold,
                )
            except LibraryError:
                fit["test"] = None  # no test frames with and without the object
            card = _card(name, source, ds, identity, fit, cfg, time.perf_counter() - t0)
            final = self.root / "objects" / name
            work = self.root / "objects" / f".adding-{name}"
            shutil.rmtree(work, ignore_errors=True)  # an add killed midway left only this, never a half object
            _copy_stages(source, work)
            torch.save({**unit.to_state(), "base": identity.to_json()}, work / PRESENCE_FILE)
            write_json(work / CARD_FILE, card)
            if final.exists():
                raise LibraryError(f"{final}: exists but is not in {LIBRARY_FILE}; move it away first")
            work.rename(final)
            self.info["base"] = self.info.get("base") or identity.to_json()
            self.info["objects"][name] = {"added": card["added"], "run": card["run"]}
            write_json(self.root / LIBRARY_FILE, self.info)
        test = fit["test"]
        log(
            f"{name}: added in {card['seconds']:.0f} s; presence on its training frames: recall "
            f"{fit['recall']:.3f}, false positives {fit['false_positive_rate']:.3f}"
            + (f"; on test: {test['recall']:.3f}, {test['false_positive_rate']:.3f}" if test else "")
        )
        return card

    def remove(self, name: str) -> None:
        """Remove an object: its folder and its line in ``library.json``; the others stay as they are."""
        with folder_lock(self.root):
            folder = self.folder(name)
            del self.info["objects"][name]
            if not self.info["objects"]:
                self.info["base"] = None  # an empty library takes the next object's base
            # the record first: a killed remove leaves a stray folder, never a name without its folder
            write_json(self.root / LIBRARY_FILE, self.info)
            shutil.rmtree(folder, ignore_errors=True)


# ----------------------------------------------------------------------------- adding


def _run_parts(run: Path) -> dict:
    """A run's Regressor (loaded), its Segmenter and model folders, object, data and metrics."""
    from mfpose.regressor.predict import RegressorError, load_regressor
    from mfpose.runs import RunFolderError, stage_folder

    if not run.is_dir():
        raise LibraryError(f"{run}: no such run folder")
    reg_dir = run / "regressor" if (run / "regressor" / "checkpoint.pt").is_file() else run
    if not (reg_dir / "checkpoint.pt").is_file():
        raise LibraryError(f"{run}: no Regressor (regressor/checkpoint.pt); train one with `mfpose pipeline run`")
    try:
        model, rcfg, _, _ = load_regressor(reg_dir)
        stages = stage_folder(run)
    except (RegressorError, RunFolderError) as e:
        raise LibraryError(str(e)) from None
    if rcfg.objects == "all":
        raise LibraryError(f"{run}: a MOL Regressor (all objects); a library entry is one object, add SOL runs")
    if not (rcfg.pretrained or rcfg.weights):
        raise LibraryError(
            f"{run}: its Regressor's base was trained from random weights, so no other object can share it"
        )
    seg_dir = stages / "segmenter"
    if not (seg_dir / "checkpoint.pt").is_file():
        raise LibraryError(
            f"{run}: no Segmenter ({seg_dir}/checkpoint.pt); the library finds each object's region with its Segmenter"
        )
    model_dir = next((f for f in (run / "model", stages / "model") if (f / "model.json").is_file()), None)
    masks = next((f for f in (run / "masks", stages / "masks") if f.is_dir()), None)  # the Labeler's
    reg_config = read_json_object(reg_dir / "config.json", LibraryError) if (reg_dir / "config.json").is_file() else {}
    metrics = read_json_object(run / "metrics.json", LibraryError) if (run / "metrics.json").is_file() else {}

    return {
        "run": run,
        "regressor": reg_dir,
        "segmenter": seg_dir,
        "model_dir": model_dir,
        "masks": masks,
        "model": model,
        "config": rcfg,
        "object": rcfg.objects,
        "data": reg_config.get("data"),
        "image_size": reg_config.get("image_size"),
        "metrics": metrics,
    }


def _dataset(data, run: Path):
    from mfpose.data.dataset import Dataset, DatasetError

    if not data:
        raise LibraryError(f"{run}: its Regressor does not say which dataset it learnt from; give it with --data")
    try:
        return Dataset.load(data)
    except DatasetError as e:
        raise LibraryError(str(e)) from None


def _input_size(ds, source: dict) -> tuple[int, int]:
    """The Regressor's input size: its training images' size (else the dataset's) at its ``image_scale``."""
    from types import SimpleNamespace

    from mfpose.regressor.predict import input_size

    return input_size(SimpleNamespace(image_size=tuple(source["image_size"] or ds.image_size)), source["config"])


def _presence_frames(ds, obj: str, splits, max_frames: int) -> list:
    """The frames of ``splits``, ``max_frames`` at the most (evenly spread, in the order of frames.csv);
    refused unless some show the object and some do not (noclass or other objects)."""
    if obj not in ds.classes:
        raise LibraryError(f"{ds.root}: no object {obj!r}; it has {', '.join(ds.classes)}")
    frames = ds.select(list(splits))
    positives = [f for f in frames if f.object == obj]
    if not positives or len(positives) == len(frames):
        raise LibraryError(
            f"{ds.root}: the {'+'.join(splits)} frames need both the {obj} and frames without it "
            f"(noclass or other objects) to learn its presence"
        )
    if len(frames) > max_frames:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_frames).round().astype(int)]
    return frames


def _frame_maps(
    ds, frames, obj: str, base, size, masks: Path | None = None
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The frames' base feature maps ``(N, C, h, w)`` and, given the Labeler's ``masks``, the object's
    coverage of their cells ``(N, h, w)`` (zero on other frames; object frames without a mask are left out)."""
    from mfpose.data.dataset import DatasetError, read_image_checked
    from mfpose.data.masks import read_mask
    from mfpose.data.paths import frame_output

    if masks is not None:
        frames = [f for f in frames if f.object != obj or frame_output(masks, ".", f, ".png").is_file()]
    maps, coverage = [], []
    base.eval()
    for i in range(0, len(frames), 64):
        chunk = frames[i : i + 64]
        try:
            chunk_maps = feature_maps(base, [read_image_checked(ds.image_path(f), ds.image_size) for f in chunk], size)
            if masks is not None:
                m = np.zeros((len(chunk), *ds.image_size), bool)
                for j, f in enumerate(chunk):
                    if f.object == obj:
                        m[j] = read_mask(frame_output(masks, ".", f, ".png"), ds.image_size)
                coverage.append(cell_coverage(torch.from_numpy(m), chunk_maps.shape[-2:]))
        except DatasetError as e:
            raise LibraryError(str(e)) from None
        maps.append(chunk_maps)
    return torch.cat(maps), (torch.cat(coverage) if masks is not None else None)


def _pasted_maps(ds, obj: str, base, size, masks: Path, cfg: LibraryConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Feature maps and coverage of the object frames' cut-outs (the Labeler's masks) pasted on
    ``cfg.paste_backgrounds``, ``paste_copies`` each, and of as many photos alone."""
    import torch.nn.functional as F

    from mfpose.data.augment import paste_on_backgrounds
    from mfpose.data.dataset import DatasetError, read_image_checked
    from mfpose.data.masks import read_mask
    from mfpose.data.paths import frame_output
    from mfpose.regressor.predict import RegressorError
    from mfpose.regressor.train import load_backgrounds

    try:
        photos = load_backgrounds(cfg.paste_backgrounds, ds.image_size)
    except RegressorError as e:
        raise LibraryError(str(e)) from None
    frames = [
        f for f in ds.select(list(cfg.splits)) if f.object == obj and frame_output(masks, ".", f, ".png").is_file()
    ]
    if not frames:
        raise LibraryError(f"{masks}: no Labeler mask of a {obj} frame of {'+'.join(cfg.splits)} to paste")
    frames = frames[:: max(1, -(-len(frames) * cfg.paste_copies // cfg.max_frames))]  # max_frames per copy in all
    gen = torch.Generator().manual_seed(cfg.seed)
    maps, coverage = [], []
    with torch.no_grad():
        for i in range(0, len(frames), 32):
            chunk = frames[i : i + 32]
            try:
                x = (
                    torch.from_numpy(np.stack([read_image_checked(ds.image_path(f), ds.image_size) for f in chunk]))
                    .permute(0, 3, 1, 2)
                    .float()
                    .div_(255)
                )
                m = torch.from_numpy(
                    np.stack([read_mask(frame_output(masks, ".", f, ".png"), ds.image_size) for f in chunk])
                ).float()[:, None]
            except DatasetError as e:
                raise LibraryError(str(e)) from None
            for _ in range(cfg.paste_copies):
                for batch, mask in (
                    (paste_on_backgrounds(x, m, photos, gen), m),
                    (paste_on_backgrounds(x, 0 * m, photos, gen), 0 * m),
                ):
                    if tuple(batch.shape[-2:]) != tuple(size):
                        batch = F.interpolate(batch, size=tuple(size), mode="area")
                    maps.append(base(batch))
                    coverage.append(cell_coverage(mask, maps[-1].shape[-2:]))
    return torch.cat(maps), torch.cat(coverage)


def _card(name: str, source: dict, ds, identity: BaseIdentity, fit: dict, cfg: LibraryConfig, seconds: float) -> dict:
    metrics = source["metrics"]
    splits = {
        s: {k: v for k, v in m.items() if k in ("n", "position_cm_mean", "orientation_deg_mean", "acc_5cm_5deg")}
        for s, m in (metrics.get("splits") or {}).items()
        if isinstance(m, dict)
    }
    rcfg = source["config"]
    return {
        "name": name,
        "object": source["object"],
        "added": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "run": str(source["run"].resolve()),
        "data": str(Path(ds.root).resolve()),
        "regressor": {"input": rcfg.input, "backbone": rcfg.backbone, "end": rcfg.end, "image_scale": rcfg.image_scale},
        "base": identity.to_json(),
        "model": source["model_dir"] is not None,
        "metrics": {"splits": splits, "segmenter_iou": metrics.get("segmenter_iou")},
        "presence": {**fit, "threshold": cfg.presence_threshold, "splits": list(cfg.splits)},
        "library_config": cfg.to_json(),
        "seconds": seconds,
    }


def _copy_stages(source: dict, work: Path) -> None:
    for stage, names in STAGE_FILES.items():
        (work / stage).mkdir(parents=True)
        for fname in names:
            if (source[stage] / fname).is_file():
                shutil.copy2(source[stage] / fname, work / stage / fname)
    if source["model_dir"] is not None:
        shutil.copytree(source["model_dir"], work / "model")


__all__ = ["Library", "LibraryError", "BaseIdentity", "base_identity", "weights_hash", "valid_name"]
