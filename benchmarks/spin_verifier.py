"""Can a learned verifier pick the mug's spin among refined spin starts? (RESULTS, issue 13; a diagnostic.)

The refiner settles a start near the right spin onto it (``refine_ablation.py``'s "8 spins, oracle pick"),
but its score cannot tell the spins apart. Here a small head on frozen ImageNet features
(``efficientnet_lite0`` at stride 8) learns to: for each hypothesis it sees the segmented crop and the
model rendered there (its colours, and its normals as colours) and gives a logit; a softmax over a frame's
hypotheses is fitted to the one nearest the truth (soft, ``TAU_DEG``). Hypotheses: a start turned about the
object's z axis (the mug's axis) by multiples of ``360 / spins`` degrees, each refined by the run's refiner.
Training starts are the training frames' true poses with noise like the Regressor's (spin 15°, tilt 5°,
1 cm; ``--draws`` per frame); the evaluated splits start from the tracker's Regressor pose. Reported per
split: the plain refined start (``base``), the oracle pick, the verifier's pick, and its pick only where its
probability exceeds 0.5 / 0.8 (else the plain one)::

    python benchmarks/spin_verifier.py data/v64 runs/g64
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from refine_ablation import cache
from torch import nn

from mfpose.backbones import load_backbone
from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import Dataset
from mfpose.geometry import quat_multiply, quat_to_matrix, rotation_error_deg, rotvec_to_quat
from mfpose.model.render import render_points
from mfpose.refine import Refiner
from mfpose.refine.render_compare import Window
from mfpose.runs import stage_folder
from mfpose.tracker.tracker import run_refine_config, spun

CROP = 64  # the window's side (px); the backbone sees it at twice that
TAU_DEG = 5.0
NOISE = dict(spin_deg=15.0, tilt_deg=5.0, cm=1.0)


def noisy(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``pose`` moved and turned at random as a Regressor's error would (``NOISE``)."""
    q = quat_multiply(rotvec_to_quat(rng.normal(0, np.radians(NOISE["tilt_deg"]), 3)), pose[3:])
    moved = np.concatenate([pose[:3] + rng.normal(0, NOISE["cm"] / 100, 3), q])
    return spun(moved, rng.normal(0, NOISE["spin_deg"]))


def frame_inputs(model, image, mask, K, poses) -> tuple[np.ndarray, np.ndarray]:
    """The segmented crop ``(3, S, S)`` uint8 and, per pose, the model's colours and normals rendered on the
    same window ``(P, 6, S, S)`` uint8 (the normals in the camera, as ``(n + 1) / 2`` colours)."""
    window = Window.around(mask, np.zeros((0, 2)), CROP, margin=0.15)
    Kc = window.A @ K
    seg = window.warp(image * mask[..., None].astype(np.uint8))
    renders = []
    for p in poses:
        normals = model.normals @ quat_to_matrix(p[3:]).T
        shaded = np.clip((normals + 1) * 127.5, 0, 255).astype(np.uint8)
        colour = render_points(model.vertices, model.colours, Kc, p, (CROP, CROP), background=(0, 0, 0))
        normal = render_points(model.vertices, shaded, Kc, p, (CROP, CROP), background=(0, 0, 0))
        renders.append(np.concatenate([colour, normal], 2).transpose(2, 0, 1))
    return seg.transpose(2, 0, 1), np.stack(renders)


def gather(ds, tracker, refiner: Refiner, cached: dict, spins: int, draws: int, seed: int = 0) -> dict:
    """Per frame (and draw): the crop, the hypotheses' renders and their errors (deg) to the truth."""
    rng = np.random.default_rng(seed)
    camera, obj, K = tracker.camera, tracker.object_name, tracker.camera.K_for(*ds.image_size)
    out = {"split": [], "crop": [], "renders": [], "err": []}
    for split, rows in cached.items():
        for f, image, mask, pose in rows:
            if mask is None or mask.sum() < 20:
                continue
            truth = label_in_camera(ds, f)
            for _ in range(draws if split == "train" else 1):
                begin = noisy(truth, rng) if split == "train" else camera.in_camera(pose, obj)
                starts = [spun(begin, 360 * k / spins) for k in range(spins)]
                refined = [refiner.pose_refiner.refine(image, mask, K, s) for s in starts]
                crop, renders = frame_inputs(refiner.model, image, mask, K, [r.pose for r in refined])
                out["split"].append(split)
                out["crop"].append(crop)
                out["renders"].append(renders)
                out["err"].append([rotation_error_deg(r.pose[None, 3:], truth[None, 3:])[0] for r in refined])
    return {k: np.asarray(v) for k, v in out.items()}


@torch.no_grad()
def features(backbone, gathered: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Frozen features of the crops ``(N, C, s, s)`` and of the renders ``(N, P, 2C, s, s)`` (colour, normals)."""
    crops, renders = [], []
    for i in range(0, len(gathered["err"]), 16):
        c = torch.from_numpy(gathered["crop"][i : i + 16]).float() / 255
        r = torch.from_numpy(gathered["renders"][i : i + 16]).float() / 255  # (B, P, 6, S, S)
        B, P = r.shape[:2]
        x = torch.cat([c, r.reshape(B * P * 2, 3, CROP, CROP)])
        f = backbone(F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False))
        crops.append(f[:B])
        renders.append(f[B:].reshape(B, P, -1, *f.shape[-2:]))
    return torch.cat(crops), torch.cat(renders)


class SpinHead(nn.Module):
    """A logit per hypothesis from the crop's features, the render's and their product and difference."""

    def __init__(self, channels: int):
        super().__init__()
        c = channels
        self.body = nn.Sequential(
            nn.Conv2d(5 * c, 96, 1), nn.ReLU(), nn.Conv2d(96, 96, 3, padding=1), nn.ReLU(), nn.Conv2d(96, 64, 3, 2, 1)
        )
        self.logit = nn.Linear(64, 1)

    def forward(self, crop: torch.Tensor, renders: torch.Tensor) -> torch.Tensor:
        B, P, c = renders.shape[0], renders.shape[1], crop.shape[1]
        f = crop[:, None].expand(-1, P, -1, -1, -1)
        colour = renders[:, :, :c]
        x = torch.cat([f, renders, f * colour, (f - colour).abs()], 2).flatten(0, 1)
        return self.logit(F.relu(self.body(x)).mean((2, 3))).view(B, P)


def soft_targets(err: np.ndarray) -> torch.Tensor:
    e = torch.from_numpy(err.astype(np.float32))
    return F.softmax(-(e - e.min(1, keepdim=True).values) / TAU_DEG, 1)


def train_head(crop, renders, err, epochs: int, seed: int = 0) -> SpinHead:
    torch.manual_seed(seed)
    head = SpinHead(crop.shape[1])
    opt = torch.optim.AdamW(head.parameters(), 1e-3, weight_decay=1e-3)
    n, batch = len(err), 32
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-3, total_steps=epochs * -(-n // batch))
    for epoch in range(epochs):
        order = np.random.default_rng(seed + epoch).permutation(n)
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            loss = -(soft_targets(err[idx]) * F.log_softmax(head(crop[idx], renders[idx]), 1)).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    return head.eval()


def report(err: np.ndarray, logits: np.ndarray) -> dict:
    rows = np.arange(len(err))
    pick, prob = logits.argmax(1), torch.softmax(torch.from_numpy(logits), 1).numpy().max(1)
    out = {"frames": len(err), "base": err[:, 0].mean(), "oracle": err.min(1).mean(), "pick": err[rows, pick].mean()}
    for bar in (0.5, 0.8):
        out[f"pick above {bar}"] = err[rows, np.where(prob > bar, pick, 0)].mean()
    return {k: round(float(v), 2) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("--splits", default="val,test,test2_bg,test2")
    ap.add_argument("--spins", type=int, default=8)
    ap.add_argument("--draws", type=int, default=2, help="noisy starts per training frame")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    t0 = time.perf_counter()
    ds = Dataset.load(args.data)
    cached, tracker = cache(ds, args.run, ["train", *args.splits.split(",")])
    refiner = Refiner.load(stage_folder(args.run) / "model", run_refine_config(args.run))
    gathered = gather(ds, tracker, refiner, cached, args.spins, args.draws)
    print(f"hypotheses refined and rendered: {time.perf_counter() - t0:.0f} s", flush=True)
    crop, renders = features(load_backbone("efficientnet_lite0", "stride8").eval(), gathered)
    train = gathered["split"] == "train"
    head = train_head(crop[train], renders[train], gathered["err"][train], args.epochs)
    with torch.no_grad():
        logits = torch.cat([head(crop[i : i + 64], renders[i : i + 64]) for i in range(0, len(crop), 64)]).numpy()
    results = {
        s: report(gathered["err"][gathered["split"] == s], logits[gathered["split"] == s])
        for s in dict.fromkeys(gathered["split"])
    }
    results["seconds"] = round(time.perf_counter() - t0)
    print(json.dumps(results, indent=1))
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
