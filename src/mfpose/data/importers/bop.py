"""Import one object of a BOP scene (https://bop.felk.cvut.cz, format "BOP toolkit") as an mfpose dataset.

Reads ``scene_gt.json``, ``scene_camera.json``, ``scene_gt_info.json`` and ``rgb/`` of one scene folder, or
of every scene folder under a split folder (e.g. ``test/``). Conventions of what it writes:

- **Label** = the chosen object's pose in the (OpenCV) camera frame: ``cam_t_m2c`` (mm) becomes metres,
  ``cam_R_m2c`` (row-major 3x3, column vectors, model -> camera) becomes an xyzw quaternion. BOP's
  rotations are not exactly orthonormal (LM-O's carry a uniform scale of up to 0.25 %): each is projected
  onto SO(3) with an SVD; one whose singular values are further than ``rotation_tolerance`` from 1, or whose
  determinant is negative, fails the import, naming every such frame.
- **Camera**: ``K`` = ``cam_K`` (one camera for the dataset: a frame whose ``cam_K`` differs fails the
  import), ``camera_to_robot`` = identity, and the object's origin pose ``O`` = identity, so
  ``inverse(camera_to_robot) ∘ O ∘ label = label`` is the object in the camera and ``mfpose data show``
  draws its axes where the object is.
- **Gripper columns**: a static camera looking at a static object has no gripper, so ``ee_*`` (E) repeats
  the label and each round's D is the identity pose (then ``relative_object_pose(E, D) = label``).
- One **round** per scene (environment ``scene_<id>``); frames whose ``visib_fract`` is below
  ``min_visible``, frames without the object and frames with several instances of it (ambiguous label) are
  left out and counted. Splits: seeded 75/10/15 % train/val/test over frames (``split_by="random"``), over
  whole scenes (``split_by="scene"``), or for a sequence in image-id order ``alternate`` (even frames train,
  odd test) or ``blocks:K`` (K contiguous blocks, even ones train, odd ones test), see
  :func:`~mfpose.data.importers.sequence_splits`.
- Images are **copied** (not linked) to ``images/<scene>/<im_id>.<ext>``; frame ids are ``<scene>_<im_id>``.
  ``bop_gt_info.csv`` keeps each frame's BOP ids, ``visib_fract``, ``bbox_obj`` and ``bbox_visib``.
- With ``models`` (the BOP ``models/`` folder): ``dataset.json`` ``objects[name]`` gets ``diameter``
  (metres, from ``models_info.json``), ``symmetric`` (it lists symmetries: ADD-S),
  ``model`` (the PLY copied to ``models/``, in millimetres,
  ``model_scale`` 0.001) and ``model_points`` (``models/<name>_points.npy``, at most 2000 mesh vertices in
  metres, for ADD / ADD-S). ``gt_masks/<scene>/<im_id>.png`` (object = 255, evaluation only) are the
  scene's own ``mask_visib/`` masks when it has them (visible part), else the mesh's silhouette rendered
  from the label (the whole object: occluders are not modelled); ``dataset.json`` ``gt_masks`` says which.
- **Training masks** (``masks``): ``none`` (default: the model-free path; mfpose's posed Labeler makes them
  from the poses and the images, never from the mesh), ``dataset`` (the scene's ``mask_visib/``, copied to
  ``masks/<image path>.png``) or ``rendered`` (the mesh's silhouettes at the label, needs ``models``: the
  object's CAD model is then used for training, which the model-free comparison must not).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, Dataset, DatasetError, Frame, Round, new_info, write_frames_csv
from mfpose.data.importers import (
    IDENTITY_POSE,
    SEQUENCE_SPLITS,
    ImporterError,
    check_sequence_split,
    copy_file,
    format_list,
    image_size_of,
    prepare_out,
    random_splits,
    sequence_splits,
)
from mfpose.data.masks import read_mask
from mfpose.geometry import matrix_to_quat, quat_rotate
from mfpose.io import read_json_object, write_image, write_json, write_text

ROTATION_TOLERANCE = 1e-2
MAX_MODEL_POINTS = 2000
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif")


@dataclass
class BopFrame:
    """One frame of the chosen object, as found in a BOP scene."""

    scene: str
    im_id: int
    gt_index: int
    pose: np.ndarray  # (7,) in the camera, metres, xyzw
    image: Path
    visib_fract: float
    bbox_obj: list
    bbox_visib: list

    @property
    def frame_id(self) -> str:
        return f"{self.scene}_{self.im_id:06d}"

    @property
    def rel_image(self) -> str:
        return f"images/{self.scene}/{self.im_id:06d}{self.image.suffix.lower()}"


# ----------------------------------------------------------------------------- PLY meshes

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(N, 3)`` float64 and triangles ``(F, 3)`` int64 of a PLY mesh (ascii or binary, either endian).

    Any extra vertex / face properties (normals, colours, texture coordinates) are read and ignored;
    polygons are fanned into triangles. A small numpy reader: BOP meshes need nothing more, and a
    dependency for 100 lines is not worth it. Raises :class:`ImporterError` naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise ImporterError(f"{path}: mesh file is missing")
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ImporterError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    body_start = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    fmt, elements = None, []  # elements: [name, count, [(prop, dtype) | (prop, (count_dtype, item_dtype))]]
    for line in data[:body_start].decode("ascii", errors="replace").splitlines()[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info", "end_header"):
            continue
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elements.append([tok[1], int(tok[2]), []])
            elif tok[0] == "property" and tok[1] == "list":
                elements[-1][2].append((tok[4], (_PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            elif tok[0] == "property":
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
        except (IndexError, KeyError, ValueError):
            raise ImporterError(f"{path}: malformed PLY header line {line!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ImporterError(f"{path}: unsupported PLY format {fmt!r}")
    try:
        parsed = _ply_body(data[body_start:], fmt, elements)
    except (ValueError, IndexError, TypeError) as e:
        raise ImporterError(f"{path}: PLY body does not match its header ({e})") from None
    vertex = parsed.get("vertex")
    if vertex is None or not all(k in vertex for k in "xyz"):
        raise ImporterError(f"{path}: PLY has no vertex element with x, y, z")
    vertices = np.stack([np.asarray(vertex[k], np.float64) for k in "xyz"], -1)
    face = parsed.get("face", {})
    polys = face.get("vertex_indices", face.get("vertex_index", []))
    faces = _triangulate(polys)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ImporterError(f"{path}: a face refers to a vertex that does not exist")
    return vertices, faces


def _triangulate(polys) -> np.ndarray:
    """Triangles ``(F, 3)`` of polygons: one ``(P, n)`` block of equal polygons or a list of index arrays (fanned)."""
    if isinstance(polys, np.ndarray) and polys.ndim == 2:
        blocks = [polys]
    else:
        by_len: dict[int, list] = {}
        for p in polys:
            by_len.setdefault(len(p), []).append(np.asarray(p))
        blocks = [np.stack(v) for k, v in by_len.items() if k >= 3]
    tris = [
        np.stack([b[:, 0], b[:, i], b[:, i + 1]], -1)
        for b in blocks
        if b.shape[1] >= 3
        for i in range(1, b.shape[1] - 1)
    ]
    return np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)


def _ply_body(body: bytes, fmt: str, elements: list) -> dict[str, dict]:
    out: dict[str, dict] = {}
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            if all(not isinstance(t, tuple) for _, t in props):
                n = count * len(props)
                block = np.array(tokens[pos : pos + n], dtype=np.float64).reshape(count, len(props))
                if block.shape[0] != count:
                    raise ValueError(f"element {name} is short")
                pos += n
                out[name] = {p: block[:, i] for i, (p, _) in enumerate(props)}
                continue
            cols: dict[str, list] = {p: [] for p, _ in props}
            for _ in range(count):
                for p, t in props:
                    if isinstance(t, tuple):
                        k = int(tokens[pos])
                        cols[p].append(np.array(tokens[pos + 1 : pos + 1 + k], dtype=np.int64))
                        pos += 1 + k
                    else:
                        cols[p].append(float(tokens[pos]))
                        pos += 1
            out[name] = cols
        return out
    endian = "<" if fmt == "binary_little_endian" else ">"
    offset = 0
    for name, count, props in elements:
        if all(not isinstance(t, tuple) for _, t in props):
            dt = np.dtype([(p, endian + t) for p, t in props])
            arr = np.frombuffer(body, dt, count, offset)
            offset += dt.itemsize * count
            out[name] = {p: arr[p] for p, _ in props}
            continue
        # Fast path: every list as long as the first row's (triangle meshes); checked, else row by row.
        sizes, probe = [], offset
        for _, t in props:
            if isinstance(t, tuple):
                k = int(np.frombuffer(body, endian + t[0], 1, probe)[0])
                sizes.append(k)
                probe += np.dtype(t[0]).itemsize + k * np.dtype(t[1]).itemsize
            else:
                probe += np.dtype(t).itemsize
        fields, si = [], 0
        for p, t in props:
            if isinstance(t, tuple):
                fields += [(p + "#n", endian + t[0]), (p, endian + t[1], (sizes[si],))]
                si += 1
            else:
                fields.append((p, endian + t))
        dt = np.dtype(fields)
        if offset + dt.itemsize * count <= len(body):
            arr = np.frombuffer(body, dt, count, offset)
            lists = [p for p, t in props if isinstance(t, tuple)]
            if all(np.all(arr[p + "#n"] == k) for p, k in zip(lists, sizes)):
                offset += dt.itemsize * count
                out[name] = {p: np.asarray(arr[p]) for p, _ in props}
                continue
        cols = {p: [] for p, _ in props}
        for _ in range(count):
            for p, t in props:
                if isinstance(t, tuple):
                    k = int(np.frombuffer(body, endian + t[0], 1, offset)[0])
                    offset += np.dtype(t[0]).itemsize
                    cols[p].append(np.frombuffer(body, endian + t[1], k, offset).astype(np.int64))
                    offset += k * np.dtype(t[1]).itemsize
                else:
                    cols[p].append(np.frombuffer(body, endian + t, 1, offset)[0])
                    offset += np.dtype(t).itemsize
        out[name] = cols
    return out


def render_silhouette(
    vertices: np.ndarray, faces: np.ndarray, pose_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """Mask ``(H, W)`` uint8 (object = 255) of a mesh (vertices in metres) at ``pose_cam`` seen through ``K``.

    Each triangle in front of the camera is projected and filled (``cv2.fillConvexPoly``, 1/16 px precision).
    """
    import cv2

    h, w = size
    mask = np.zeros((h, w), np.uint8)
    pts = pose_cam[:3] + quat_rotate(np.broadcast_to(pose_cam[3:], (len(vertices), 4)), vertices)
    tri = pts[faces]  # (F, 3, 3)
    front = np.all(tri[..., 2] > 1e-6, axis=1)
    uvw = tri[front] @ np.asarray(K, np.float64).T
    uv = uvw[..., :2] / uvw[..., 2:3]
    uv = np.clip(uv, -4 * max(h, w), 4 * max(h, w))  # keep int32 after the 16x shift
    fixed = np.round(uv * 16).astype(np.int32)
    for t in fixed:
        cv2.fillConvexPoly(mask, t, 255, lineType=cv2.LINE_8, shift=4)
    return mask


def load_model_points(root: str | Path, obj: str) -> np.ndarray:
    """The model points ``(M, 3)`` in metres that an import with models stored for ``obj`` (for ADD / ADD-S)."""
    ds_info = json.loads((Path(root) / "dataset.json").read_text())
    rel = (ds_info.get("objects") or {}).get(obj, {}).get("model_points")
    if rel is None:
        raise ImporterError(f"{Path(root) / 'dataset.json'}: object {obj!r} has no model_points (import with --models)")
    return np.load(Path(root) / rel)


# ----------------------------------------------------------------------------- reading a scene


def _read_json(path: Path) -> dict:
    return read_json_object(
        path, ImporterError, "missing (a BOP scene needs scene_gt.json, scene_camera.json, scene_gt_info.json)"
    )


def find_scenes(scene_dir: str | Path) -> list[Path]:
    """``scene_dir`` itself when it holds ``scene_gt.json``, else its sub-folders that do, sorted."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise ImporterError(f"{scene_dir}: no such folder")
    if (scene_dir / "scene_gt.json").is_file():
        return [scene_dir]
    scenes = sorted(p for p in scene_dir.iterdir() if (p / "scene_gt.json").is_file())
    if not scenes:
        raise ImporterError(f"{scene_dir}: no scene_gt.json in it or in its sub-folders; is it a BOP scene folder?")
    return scenes


def _find_image(scene: Path, im_id: int) -> Path:
    for sub in ("rgb", "gray"):
        for suffix in IMAGE_SUFFIXES:
            p = scene / sub / f"{im_id:06d}{suffix}"
            if p.is_file():
                return p
    raise ImporterError(f"{scene / 'rgb'}: no image {im_id:06d}.png or .jpg for image id {im_id} of scene_gt.json")


def _rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """The nearest rotation to ``R`` (SVD) and how far ``R`` is from one (max |singular value - 1|, inf if det < 0)."""
    U, s, Vt = np.linalg.svd(R)
    if np.linalg.det(U @ Vt) < 0:
        return R, float("inf")
    return U @ Vt, float(np.max(np.abs(s - 1.0)))


REPORT_DEVIATION = 1e-3  # rotations further than this from orthonormal are named in the import report


def read_scene(
    scene: Path, obj_id: int, min_visible: float, rotation_tolerance: float
) -> tuple[list[BopFrame], np.ndarray | None, dict]:
    """Frames of object ``obj_id`` in one BOP scene, the scene's ``K`` (3x3) and counts of frames left out.

    Raises :class:`ImporterError` for missing or malformed files, differing ``cam_K``, and (listing every
    frame) rotations that are not rotations within ``rotation_tolerance``.
    """
    gt = _read_json(scene / "scene_gt.json")
    cam = _read_json(scene / "scene_camera.json")
    info = _read_json(scene / "scene_gt_info.json")
    counts = {"images": len(gt), "without_object": 0, "several_instances": 0, "below_min_visible": 0}
    frames: list[BopFrame] = []
    bad_rot: list[str] = []
    worst = 0.0
    K0, K0_id = None, None
    try:
        keys = sorted(gt, key=int)
    except ValueError:
        raise ImporterError(f"{scene / 'scene_gt.json'}: keys must be image ids (integers)") from None
    for key in keys:
        im_id = int(key)
        where = f"{scene / 'scene_gt.json'} image {im_id}"
        try:
            idx = [i for i, g in enumerate(gt[key]) if int(g["obj_id"]) == obj_id]
        except (TypeError, KeyError, ValueError):
            raise ImporterError(f"{where}: each entry needs an integer obj_id") from None
        if not idx:
            counts["without_object"] += 1
            continue
        if len(idx) > 1:
            counts["several_instances"] += 1
            continue
        i = idx[0]
        try:
            gi = info[key][i]
            visib, bbox_obj, bbox_visib = float(gi["visib_fract"]), list(gi["bbox_obj"]), list(gi["bbox_visib"])
        except (KeyError, IndexError, TypeError, ValueError):
            raise ImporterError(
                f"{scene / 'scene_gt_info.json'}: no visib_fract / bbox_visib for image {im_id}, instance {i}"
            ) from None
        if visib < min_visible:
            counts["below_min_visible"] += 1
            continue
        try:
            K = np.asarray(cam[key]["cam_K"], np.float64).reshape(3, 3)
        except (KeyError, TypeError, ValueError):
            raise ImporterError(f"{scene / 'scene_camera.json'}: no 3x3 cam_K for image {im_id}") from None
        if K0 is None:
            K0, K0_id = K, im_id
        elif not np.allclose(K, K0, rtol=1e-6, atol=1e-6):
            raise ImporterError(
                f"{scene / 'scene_camera.json'}: cam_K of image {im_id} differs from that of image {K0_id}; "
                "an mfpose dataset has one camera, import such images separately"
            )
        try:
            R = np.asarray(gt[key][i]["cam_R_m2c"], np.float64).reshape(3, 3)
            t = np.asarray(gt[key][i]["cam_t_m2c"], np.float64).reshape(3) / 1000.0
        except (KeyError, TypeError, ValueError):
            raise ImporterError(f"{where}: cam_R_m2c must be 9 numbers and cam_t_m2c 3") from None
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ImporterError(f"{where}: cam_R_m2c or cam_t_m2c is not finite")
        R_proj, dev = _rotation(R)
        worst = max(worst, dev)
        if REPORT_DEVIATION < dev <= rotation_tolerance:
            counts.setdefault("reorthonormalised", []).append(im_id)
        if dev > rotation_tolerance:
            bad_rot.append(f"{im_id} ({'det < 0' if dev == float('inf') else f'off by {dev:.3g}'})")
            continue
        frames.append(
            BopFrame(
                scene=scene.name,
                im_id=im_id,
                gt_index=i,
                pose=np.concatenate([t, matrix_to_quat(R_proj)]),
                image=_find_image(scene, im_id),
                visib_fract=visib,
                bbox_obj=bbox_obj,
                bbox_visib=bbox_visib,
            )
        )
    if bad_rot:
        raise ImporterError(
            f"{scene / 'scene_gt.json'}: cam_R_m2c of object {obj_id} is not a rotation (singular values "
            f"further than {rotation_tolerance:g} from 1) in image{'s' if len(bad_rot) > 1 else ''} "
            f"{format_list(bad_rot, 20)}"
        )
    counts["max_rotation_deviation"] = worst
    return frames, K0, counts


# ----------------------------------------------------------------------------- the import


def import_bop(
    scene_dir: str | Path,
    out: str | Path,
    obj_id: int,
    models: str | Path | None = None,
    min_visible: float = 0.1,
    seed: int = 0,
    split_by: str = "random",
    rotation_tolerance: float = ROTATION_TOLERANCE,
    masks: str = "none",
) -> dict:
    """Import object ``obj_id`` of the BOP scene(s) under ``scene_dir`` into the new dataset folder ``out``.

    Returns a summary: ``frames`` written, ``splits`` counts, per-scene ``skipped`` counts, ``object`` name.
    Everything is checked before anything is written; bad input raises :class:`ImporterError`.
    """
    if split_by != "scene":
        try:
            check_sequence_split(split_by)
        except ValueError:
            raise ImporterError(f"--split must be scene, {SEQUENCE_SPLITS}, not {split_by!r}") from None
    if masks not in ("none", "dataset", "rendered"):
        raise ImporterError(f"--masks must be none, dataset or rendered, not {masks!r}")
    if masks == "rendered" and models is None:
        raise ImporterError("--masks rendered draws the mesh's silhouettes: give --models")
    if not 0.0 <= min_visible <= 1.0:
        raise ImporterError(f"--min-visible must be within 0..1, not {min_visible}")
    name = f"obj_{obj_id:06d}"
    scenes = find_scenes(scene_dir)
    if split_by == "scene" and len(scenes) < 2:
        raise ImporterError(f"{scene_dir}: --split-by scene needs at least 2 scene folders, found {len(scenes)}")
    per_scene, K, K_from, skipped, present = [], None, None, {}, set()
    for scene in scenes:
        frames, K_s, counts = read_scene(scene, obj_id, min_visible, rotation_tolerance)
        skipped[scene.name] = counts
        if counts["without_object"] < counts["images"]:
            present.add(scene.name)
        if K_s is not None:
            if K is None:
                K, K_from = K_s, scene
            elif not np.allclose(K_s, K, rtol=1e-6, atol=1e-6):
                raise ImporterError(
                    f"{scene / 'scene_camera.json'}: cam_K differs from that of {K_from}; "
                    "an mfpose dataset has one camera, import the scenes separately"
                )
        per_scene.append((scene, frames))
    all_frames = [f for _, fs in per_scene for f in fs]
    if not present:
        ids = sorted({int(g["obj_id"]) for s in scenes for v in _read_json(s / "scene_gt.json").values() for g in v})
        raise ImporterError(
            f"{scene_dir}: object {obj_id} is in no scene_gt.json here; its objects are {format_list(ids, 30)}"
        )
    if not all_frames:
        raise ImporterError(f"{scene_dir}: no image shows object {obj_id} alone with visib_fract >= {min_visible:g}")

    sizes = {}
    for f in all_frames:
        sizes.setdefault(image_size_of(f.image), f.image)
    if len(sizes) > 1:
        (s0, p0), (s1, p1) = list(sizes.items())[:2]
        raise ImporterError(f"{p1}: image is {s1[0]}x{s1[1]} but {p0} is {s0[0]}x{s0[1]}; every image must be one size")
    size = next(iter(sizes))

    mesh = None
    if models is not None:
        mesh = _read_models(Path(models), obj_id)
    if masks == "dataset":
        _check_mask_visib(per_scene)

    # Splits, rounds and frames.
    rng = np.random.default_rng(seed)
    if split_by != "scene":  # over the frames, in scene then image-id order (the sequence's)
        try:
            splits = iter(sequence_splits(len(all_frames), split_by, rng))
        except ValueError as e:
            raise ImporterError(f"{scene_dir}: {e}") from None
        split_of = [[next(splits) for _ in fs] for _, fs in per_scene]
    else:
        scene_split = random_splits(len(per_scene), rng)
        if "train" not in scene_split:
            scene_split[0] = "train"
        split_of = [[scene_split[i]] * len(fs) for i, (_, fs) in enumerate(per_scene)]
    out = prepare_out(out)
    frames, rounds = [], []
    for r, ((scene, fs), splits_r) in enumerate(zip(per_scene, split_of), start=1):
        if not fs:
            continue
        env = f"scene_{scene.name}"
        rounds.append(
            Round(
                object=name,
                round=r,
                environment=env,
                grasp="",
                D=IDENTITY_POSE.tolist(),
                targets=skipped[scene.name]["images"],
                reached=len(fs),
                extra={"bop_scene": str(scene), "skipped": skipped[scene.name]},
            )
        )
        for f, split in zip(fs, splits_r):
            frames.append(
                Frame(
                    frame_id=f.frame_id,
                    image=f.rel_image,
                    object=name,
                    class_id=1,
                    round=r,
                    environment=env,
                    split=split,
                    ee_pose=f.pose,
                    pose=f.pose,
                )
            )

    for f in all_frames:
        copy_file(f.image, out / f.rel_image)
    info = new_info(
        [NOCLASS, name],
        size,
        K,
        IDENTITY_POSE,
        {name: IDENTITY_POSE},
        source="bop",
        bop={
            "scenes": [str(s) for s in scenes],
            "obj_id": obj_id,
            "min_visible": min_visible,
            "seed": seed,
            "split_by": split_by,
            "rotation_tolerance": rotation_tolerance,
        },
        ee_convention="static camera, no gripper: ee_* repeat the label and D is the identity",
    )
    gt_masks = None
    if mesh is not None:
        vertices, faces, diameter, ply, symmetric = mesh
        obj_info = info["objects"][name]
        obj_info["diameter"] = diameter
        obj_info["symmetric"] = symmetric
        copy_file(ply, out / "models" / ply.name)
        obj_info.update(model=f"models/{ply.name}", model_scale=0.001, model_points=f"models/{name}_points.npy")
        pick = np.random.default_rng(seed).choice(len(vertices), min(MAX_MODEL_POINTS, len(vertices)), replace=False)
        buf = io.BytesIO()
        np.save(buf, vertices[np.sort(pick)])
        _write_bytes(out / obj_info["model_points"], buf.getvalue())
        gt_masks = _write_masks(per_scene, out, vertices, faces, K, size)
        info["gt_masks"] = gt_masks
    info["training_masks"] = masks
    if masks != "none":
        _write_training_masks(per_scene, out, masks, mesh, K, size)
    _write_gt_info(out / "bop_gt_info.csv", all_frames)
    ds = Dataset(root=out, info=info, frames=frames, rounds=rounds)
    write_json(out / "rounds.json", {"rounds": [r.to_json() for r in rounds]})
    write_frames_csv(out / "frames.csv", frames)
    write_json(out / "dataset.json", info)  # last
    counts = {s: sum(f.split == s for f in frames) for s in ("train", "val", "test")}
    return {
        "object": name,
        "frames": len(frames),
        "splits": counts,
        "skipped": skipped,
        "dataset": ds,
        "gt_masks": gt_masks,
        "image_size": size,
    }


def _write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    from mfpose.io import atomic_write

    return atomic_write(path, lambda p: p.write_bytes(data))


def _read_models(models: Path, obj_id: int) -> tuple[np.ndarray, np.ndarray, float, Path, bool]:
    doc = _read_json(models / "models_info.json") if (models / "models_info.json").is_file() else None
    if doc is None:
        raise ImporterError(f"{models / 'models_info.json'}: missing (a BOP models folder has one)")
    try:
        diameter = float(doc[str(obj_id)]["diameter"]) / 1000.0
    except (KeyError, TypeError, ValueError):
        raise ImporterError(f"{models / 'models_info.json'}: no diameter for object {obj_id}") from None
    ply = models / f"obj_{obj_id:06d}.ply"
    vertices, faces = read_ply(ply)
    if len(faces) == 0:
        raise ImporterError(f"{ply}: the mesh has no faces, so no mask can be drawn from it")
    symmetric = any(k in doc[str(obj_id)] for k in ("symmetries_discrete", "symmetries_continuous"))
    return vertices / 1000.0, faces, diameter, ply, symmetric


def _write_masks(per_scene, out: Path, vertices, faces, K, size) -> str:
    """Write ``gt_masks/`` for every frame: BOP ``mask_visib`` where the scene has it, else rendered silhouettes."""
    kinds = set()
    for scene, fs in per_scene:
        for f in fs:
            dst = out / "gt_masks" / f.scene / f"{f.im_id:06d}.png"
            try:
                mask = read_mask(_mask_visib(scene, f), size)
            except DatasetError:
                mask = None
            if mask is not None:
                kinds.add("visible")
                write_image(dst, mask.astype(np.uint8) * 255)
            else:
                kinds.add("silhouette")
                write_image(dst, render_silhouette(vertices, faces, f.pose, K, size))
    if kinds == {"visible"}:
        return "visible (BOP mask_visib)"
    return "silhouette (mesh rendered at the label, occluders ignored)" + (", some visible" if len(kinds) > 1 else "")


def _mask_visib(scene: Path, f: BopFrame) -> Path:
    return scene / "mask_visib" / f"{f.im_id:06d}_{f.gt_index:06d}.png"


def _check_mask_visib(per_scene) -> None:
    for scene, fs in per_scene:
        for f in fs:
            if not _mask_visib(scene, f).is_file():
                raise ImporterError(
                    f"{_mask_visib(scene, f)}: missing; --masks dataset needs the scene's mask_visib/ for every frame"
                )


def _write_training_masks(per_scene, out: Path, kind: str, mesh, K, size) -> None:
    """``masks/<image path>.png`` (object = 255): the scene's ``mask_visib`` (``dataset``) or the mesh's
    silhouette at the label (``rendered``)."""
    for f, src in [(f, _mask_visib(scene, f)) for scene, fs in per_scene for f in fs]:
        dst = out / "masks" / Path(f.rel_image).with_suffix(".png")
        if kind == "dataset":
            write_image(dst, read_mask(src, size, ImporterError).astype(np.uint8) * 255)
        else:
            write_image(dst, render_silhouette(mesh[0], mesh[1], f.pose, K, size))


def _write_gt_info(path: Path, frames: list[BopFrame]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame_id", "scene", "im_id", "gt_index", "visib_fract", "bbox_obj", "bbox_visib"])
    for f in frames:
        w.writerow(
            [
                f.frame_id,
                f.scene,
                f.im_id,
                f.gt_index,
                f"{f.visib_fract:.6f}",
                " ".join(map(str, f.bbox_obj)),
                " ".join(map(str, f.bbox_visib)),
            ]
        )
    write_text(path, buf.getvalue())


__all__ = ["import_bop", "read_scene", "find_scenes", "read_ply", "render_silhouette", "load_model_points", "BopFrame"]
