"""How far the self-built model alone takes orientation on test2 (a diagnostic for issue 13, not a stage).

For test2 frames of one object: retrieve the training orientations whose rendered silhouette (the
model's, cropped to its box) best matches the frame's mask (cropped alike), start a pose from each of
the best K (translation from the mask's centre and size), refine it with ``mfpose.refine``, keep the one
with the highest silhouette IoU. Masks here are the simulator's (an oracle: what a perfect Segmenter
would give), so this bounds what the model can add before mask errors.

    python benchmarks/model_retrieval_check.py data/sim0 runs/label_mug/model --object mug --frames 40
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import Dataset
from mfpose.data.ground_truth import load_gt_mask
from mfpose.data.masks import read_mask
from mfpose.geometry import rotation_error_deg
from mfpose.model import ObjectModel
from mfpose.model.render import depth_map
from mfpose.refine import refine_pose

CROP = 48


def box_crop(mask: np.ndarray) -> np.ndarray | None:
    """The mask cut to its box, padded square and resized to CROP x CROP (scale and shift removed)."""
    ys, xs = np.nonzero(mask)
    if len(xs) < 20:
        return None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    side = max(y1 - y0, x1 - x0)
    canvas = np.zeros((side, side), np.uint8)
    oy, ox = (side - (y1 - y0)) // 2, (side - (x1 - x0)) // 2
    canvas[oy : oy + y1 - y0, ox : ox + x1 - x0] = mask[y0:y1, x0:x1]
    return cv2.resize(canvas, (CROP, CROP), interpolation=cv2.INTER_AREA) > 0


def start_pose(rotation_pose: np.ndarray, mask: np.ndarray, rendered: np.ndarray, K: np.ndarray) -> np.ndarray:
    """A pose with the candidate's rotation, moved so that its silhouette's size and centre match the mask's."""
    z = rotation_pose[2] * np.sqrt(rendered.sum() / max(mask.sum(), 1))
    ys, xs = np.nonzero(mask)
    ry, rx = np.nonzero(rendered)
    # the object's origin sits where the candidate's silhouette centre is offset from its projected origin
    origin_uv = (K @ rotation_pose[:3])[:2] / rotation_pose[2]
    offset = (origin_uv - [rx.mean(), ry.mean()]) * rotation_pose[2] / z
    u, v = np.array([xs.mean(), ys.mean()]) + offset
    t = z * np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    return np.concatenate([t, rotation_pose[3:]])


def segmented_crop(image: np.ndarray, mask: np.ndarray, size: int = 160) -> np.ndarray:
    """The object's pixels (background black) in its box, padded square with a margin, ``size`` x ``size``."""
    ys, xs = np.nonzero(mask)
    cy, cx, half = (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2, 0.6 * max(np.ptp(ys), np.ptp(xs)) + 2
    M = np.array(
        [
            [size / (2 * half), 0, size / 2 - cx * size / (2 * half)],
            [0, size / (2 * half), size / 2 - cy * size / (2 * half)],
        ]
    )
    return cv2.warpAffine(image * mask[..., None], M, (size, size), flags=cv2.INTER_AREA)


@torch.no_grad()
def crop_features(crops: list[np.ndarray]) -> torch.Tensor:
    """L2-normalised GAP features (stride 16 and 32 of the ImageNet efficientnet_lite0) of RGB crops."""
    from mfpose.backbones import load_backbone

    net = load_backbone("efficientnet_lite0", "stride32").eval()
    out = []
    for i in range(0, len(crops), 32):
        x = torch.as_tensor(np.stack(crops[i : i + 32])).permute(0, 3, 1, 2).float() / 255
        f16, f32 = net.features(x, ["stride16", "stride32"])
        out.append(torch.cat([f16.mean((2, 3)), f32.mean((2, 3))], 1))
    return torch.nn.functional.normalize(torch.cat(out), dim=1)


def feature_retrieval(ds: Dataset, model_card: dict, name: str, test: list, top: int) -> dict:
    """Orientation error of the training frame whose segmented crop's features are nearest (the
    Labeler's masks for training, the simulator's for test2)."""
    masks = Path(model_card["masks"])
    train = [f for f in ds.select(("train", "val"), [name])]
    train_crops = [segmented_crop(ds_image(ds, f), read_mask(masks / Path(f.image).with_suffix(".png"))) for f in train]
    test_crops = [segmented_crop(ds_image(ds, f), load_gt_mask(ds.root, f)) for f in test]
    sim = crop_features(test_crops) @ crop_features(train_crops).T
    poses = [label_in_camera(ds, f) for f in train]
    rows = []
    for f, s in zip(test, sim):
        truth = label_in_camera(ds, f)
        errors = [float(rotation_error_deg(poses[k][3:], truth[3:])) for k in torch.argsort(s, descending=True)[:top]]
        nearest = min(float(rotation_error_deg(p[3:], truth[3:])) for p in poses)
        rows.append({"top1_deg": errors[0], f"best_of_{top}_deg": min(errors), "nearest_training_deg": nearest})
    return {
        k: {"mean": float(np.mean([r[k] for r in rows])), "median": float(np.median([r[k] for r in rows]))}
        for k in rows[0]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("model", type=Path)
    ap.add_argument("--object", required=True)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--candidates", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--retrieval", choices=("silhouette", "features"), default="silhouette")
    args = ap.parse_args()
    torch.set_num_threads(2)
    ds, model = Dataset.load(args.data), ObjectModel.load(args.model)
    K = np.asarray(ds.K, np.float64)
    train = [label_in_camera(ds, f) for f in ds.select(("train", "val"), [args.object])]
    test = [f for f in ds.select("test2", [args.object]) if load_gt_mask(ds.root, f).sum() >= 200]
    test = [test[i] for i in np.linspace(0, len(test) - 1, min(args.frames, len(test))).round().astype(int)]
    if args.retrieval == "features":
        print(json.dumps(feature_retrieval(ds, model.card, args.object, test, args.candidates), indent=1))
        return
    sils = [np.isfinite(depth_map(model.vertices, K, p, ds.image_size)) for p in train]
    crops = [box_crop(s) for s in sils]
    rows, t0 = [], time.time()
    for f in test:
        truth, mask = label_in_camera(ds, f), load_gt_mask(ds.root, f)
        target = box_crop(mask)
        if target is None:
            continue
        scores = np.array([(c & target).sum() / max((c | target).sum(), 1) if c is not None else 0 for c in crops])
        order = np.argsort(-scores)[: args.candidates]
        nearest = min(float(rotation_error_deg(p[3:], truth[3:])) for p in train)
        best = None
        for k in order:
            start = start_pose(train[k], mask, sils[k], K)
            r = refine_pose(model, ds_image(ds, f), mask, K, start, steps=40, points=300, crop=32)
            if best is None or r.iou > best[1].iou:
                best = (k, r, start)
        k, r, start = best
        rows.append(
            {
                "frame": f.frame_id,
                "nearest_training_deg": nearest,
                "retrieved_deg": float(rotation_error_deg(train[order[0]][3:], truth[3:])),
                "refined_deg": float(rotation_error_deg(r.pose[3:], truth[3:])),
                "refined_cm": float(np.linalg.norm(r.pose[:3] - truth[:3]) * 100),
                "start_cm": float(np.linalg.norm(start[:3] - truth[:3]) * 100),
                "iou": r.iou,
            }
        )
    seconds = time.time() - t0
    keys = ["nearest_training_deg", "retrieved_deg", "refined_deg", "start_cm", "refined_cm", "iou"]
    summary = {
        k: {"mean": float(np.mean([r[k] for r in rows])), "median": float(np.median([r[k] for r in rows]))}
        for k in keys
    }
    summary.update(frames=len(rows), seconds_per_frame=seconds / max(len(rows), 1), candidates=args.candidates)
    print(json.dumps(summary, indent=1))
    if args.out:
        args.out.write_text(json.dumps({"summary": summary, "frames": rows}, indent=1))


def ds_image(ds: Dataset, frame) -> np.ndarray:
    from mfpose.data.dataset import read_image_checked

    return read_image_checked(ds.image_path(frame), ds.image_size)


if __name__ == "__main__":
    main()
