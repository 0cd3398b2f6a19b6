"""The ``mfpose`` command line: one sub-command group per stage, no logic beyond parsing and printing."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(help="Learn to track the 6-DoF pose of an unseen object from RGB, with no 3D model and no labels.",
                  no_args_is_help=True, pretty_exceptions_enable=False)  # fmt: skip
collect_app = typer.Typer(help="Collect a dataset.", no_args_is_help=True)
data_app = typer.Typer(help="Check and look at datasets.", no_args_is_help=True)
app.add_typer(collect_app, name="collect")
app.add_typer(data_app, name="data")
console = Console()
err = Console(stderr=True, soft_wrap=True)  # one sentence stays one line, for people and for grep


def fail(message: str, code: int = 1) -> None:
    """Print one clear sentence and exit non-zero (no traceback for bad input)."""
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


@collect_app.command("sim")
def collect_sim_cmd(
    out: Path = typer.Argument(..., help="Dataset folder to write (or to resume)."),
    objects: str = typer.Option("mug,pitcher,remote", help="Comma-separated objects: mug, pitcher, remote."),
    image_size: str = typer.Option("240x427", help="HEIGHTxWIDTH of the images."),
    seed: int = typer.Option(0, help="Seed of everything random: grid rotations, splits, textures, noise."),
    grid: str = typer.Option("27x9", help="POSITIONSxROTATIONS of the conical target grid."),
    backgrounds: Optional[Path] = typer.Option(None, help="Photos texturing the 'wall' environment (rounds 1-2)."),
    test2_backgrounds: Optional[Path] = typer.Option(None, help="Photos texturing the 'room' environment (test2)."),
    rotation_range: float = typer.Option(40.0, help="Bound of each Euler angle of the target rotations (deg)."),
    noise_d_mm: float = typer.Option(0.0, help="Std of the object's placement error at O (mm), corrupting D."),
    noise_d_deg: float = typer.Option(0.0, help="Std of the placement rotation error (deg)."),
    noise_e_mm: float = typer.Option(0.0, help="Std of the recorded end-effector position noise (mm)."),
    noise_e_deg: float = typer.Option(0.0, help="Std of the recorded end-effector rotation noise (deg)."),
    hz: float = typer.Option(0.0, help="Continuous mode: record at this rate while moving (0: one frame per target)."),
    workers: int = typer.Option(0, help="Parallel simulator processes (0: one per CPU core)."),
) -> None:
    """Simulate the thesis' collection protocol with a Panda arm and write a dataset (resumable)."""
    from mfpose.config import CollectConfig, parse_image_size
    from mfpose.data.sim.collect import CollectionError, collect_sim, collection_summary

    try:
        cfg = CollectConfig(
            objects=[o.strip() for o in objects.split(",") if o.strip()], image_size=parse_image_size(image_size),
            seed=seed, grid=grid, rotation_range_deg=rotation_range,
            backgrounds=str(backgrounds) if backgrounds else None,
            test2_backgrounds=str(test2_backgrounds) if test2_backgrounds else None,
            noise_d_mm=noise_d_mm, noise_d_deg=noise_d_deg, noise_e_mm=noise_e_mm, noise_e_deg=noise_e_deg, hz=hz,
        )  # fmt: skip
        ds = collect_sim(cfg, out, workers=workers or None)
    except (CollectionError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    rounds = Table("object", "round", "environment", "grasp", "reached", "IK failures", title="Rounds")
    for r in ds.rounds:
        rounds.add_row(r.object, str(r.round), r.environment, r.grasp or "-", str(r.reached), str(r.ik_failures))
    console.print(rounds)
    _print_summary(collection_summary(ds))
    console.print(f"wrote {len(ds.frames)} frames to {out}")


def _print_summary(rows: list[dict]) -> None:
    t = Table("object", "split", "frames", "mean-pose baseline cm", "mean-pose baseline deg", title="Splits")
    for r in rows:
        cm = f"{r['position_cm_mean']:.2f}" if "position_cm_mean" in r else "-"
        deg = f"{r['orientation_deg_mean']:.2f}" if "orientation_deg_mean" in r else "-"
        t.add_row(r["object"], r["split"], str(r["n"]), cm, deg)
    console.print(t)


@data_app.command("validate")
def data_validate(
    root: Path = typer.Argument(..., help="Dataset folder."),
    skip_images: bool = typer.Option(False, help="Check the manifests only, not every image file."),
) -> None:
    """Check a dataset and name every problem; exit 0 only when it is valid."""
    from mfpose.data.dataset import Dataset, validate_dataset

    problems = validate_dataset(root, check_images=not skip_images)
    if problems:
        for p in problems[:200]:
            err.print(f"- {p}", highlight=False, soft_wrap=True)
        if len(problems) > 200:
            err.print(f"... and {len(problems) - 200} more", highlight=False)
        fail(f"{root}: {len(problems)} problem{'s' if len(problems) > 1 else ''}")
    ds = Dataset.load(root)
    counts = {s: len(ds.select(s)) for s in ("train", "val", "test", "test2", "test2_bg")}
    console.print(f"{root}: valid, {len(ds.frames)} frames (" + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + ")")


@data_app.command("show")
def data_show(
    root: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Option(..., "--out", help="Contact sheet to write (PNG or JPEG)."),
    n: int = typer.Option(48, help="Number of frames, spread over objects and rounds."),
    columns: int = typer.Option(8, help="Thumbnails per row."),
    seed: int = typer.Option(0, help="Which frames are picked."),
) -> None:
    """Write a contact sheet with each label's pose axes drawn on its image via the camera model."""
    from mfpose.data.contact_sheet import write_contact_sheet
    from mfpose.data.dataset import Dataset, DatasetError

    try:
        write_contact_sheet(Dataset.load(root), out, n=n, columns=columns, seed=seed)
    except DatasetError as e:
        fail(str(e))
    console.print(f"wrote {out}")


@app.command("demo")
def demo(
    out: Path = typer.Option(Path("demo_run"), help="Folder for the demo's dataset and pictures."),
    seed: int = typer.Option(0, help="Seed of the simulated collection."),
) -> None:
    """Collect a small simulated dataset, validate it and write its contact sheet."""
    from mfpose.config import CollectConfig
    from mfpose.data.contact_sheet import write_contact_sheet
    from mfpose.data.dataset import validate_dataset
    from mfpose.data.sim.collect import CollectionError, collect_sim, collection_summary

    data = out / "data"
    try:
        ds = collect_sim(CollectConfig(grid="9x4", seed=seed), data)
    except CollectionError as e:
        fail(str(e))
    problems = validate_dataset(data)
    if problems:
        fail(f"the demo dataset is invalid: {problems[0]}")
    _print_summary(collection_summary(ds))
    sheet = write_contact_sheet(ds, out / "contact_sheet.png", n=42, columns=7)
    console.print(f"dataset: {data} ({len(ds.frames)} frames, valid)\ncontact sheet: {sheet}")


# ----------------------------------------------------------------------------- import (issue 8)
import_app = typer.Typer(help="Import real data (BOP scenes, ROS bags, a folder of images) as a dataset.",
                         no_args_is_help=True)  # fmt: skip
app.add_typer(import_app, name="import")


def _import_report(summary: dict, out: Path) -> None:
    splits = ", ".join(f"{k} {v}" for k, v in summary["splits"].items() if v)
    console.print(f"wrote {summary['frames']} frames of {summary['object']} to {out} ({splits})")


@import_app.command("bop")
def import_bop_cmd(
    scene_dir: Path = typer.Argument(..., help="A BOP scene folder (scene_gt.json, scene_camera.json, rgb/) or a folder of scenes."),
    out: Path = typer.Argument(..., help="New dataset folder to write."),
    object_id: int = typer.Option(..., "--object", help="BOP obj_id of the object to import."),
    models: Optional[Path] = typer.Option(None, help="BOP models folder (models_info.json, obj_*.ply): diameter, points, masks."),
    min_visible: float = typer.Option(0.1, help="Leave out frames whose visib_fract is below this."),
    seed: int = typer.Option(0, help="Seed of the 75/10/15 split."),
    split_by: str = typer.Option("random", help="Split frames at random, or whole scenes ('scene')."),
    rotation_tolerance: float = typer.Option(1e-2, help="Largest |singular value - 1| of cam_R_m2c accepted."),
) -> None:
    """Import one object of a BOP scene: its pose in the camera is the label."""
    from mfpose.data.importers import ImporterError
    from mfpose.data.importers.bop import import_bop

    try:
        s = import_bop(scene_dir, out, object_id, models=models, min_visible=min_visible, seed=seed,
                       split_by=split_by, rotation_tolerance=rotation_tolerance)  # fmt: skip
    except ImporterError as e:
        fail(str(e))
    for scene, c in s["skipped"].items():
        console.print(f"scene {scene}: {c['images']} images, left out {c['without_object']} without the object, "
                      f"{c['several_instances']} with several instances, {c['below_min_visible']} below "
                      f"--min-visible {min_visible:g}; rotations off orthonormal by up to "
                      f"{c.get('max_rotation_deviation', 0):.2g}", highlight=False)  # fmt: skip
        fixed = c.get("reorthonormalised", [])
        if fixed:
            console.print(f"scene {scene}: {len(fixed)} rotations off orthonormal by more than 1e-3 were projected onto "
                          f"SO(3): images {', '.join(map(str, fixed))}", highlight=False)  # fmt: skip
    if s["gt_masks"]:
        console.print(f"gt_masks: {s['gt_masks']}", highlight=False)
    _import_report(s, out)


@import_app.command("rosbag")
def import_rosbag_cmd(
    bags: list[Path] = typer.Argument(..., help="Bag files (ROS 1 .bag) or folders (ROS 2), then the output folder."),
    image_topic: str = typer.Option(..., help="sensor_msgs/Image or CompressedImage topic."),
    object_name: str = typer.Option(..., "--object", help="Name of the object held."),
    pose_topic: Optional[str] = typer.Option(None, help="geometry_msgs/PoseStamped topic of the end effector."),
    tf_parent: Optional[str] = typer.Option(None, help="TF frame the end effector is expressed in (e.g. base_link)."),
    tf_child: Optional[str] = typer.Option(None, help="TF frame of the end effector."),
    tolerance: float = typer.Option(0.02, help="Largest image-to-pose time difference (s)."),
    rounds: Optional[str] = typer.Option(None, help="Rounds as time ranges 't0-t1,t2-t3' (s since the bag start); default one per bag."),
    round_origin: str = typer.Option("first", help="Each round's D: 'first' synchronised pose, or x,y,z,qx,qy,qz,qw."),
    seed: int = typer.Option(0, help="Seed of the 75/10/15 split."),
) -> None:
    """Import ROS 1 / ROS 2 bags: images synchronised with end-effector poses, labels E·D⁻¹ per round."""
    from mfpose.data.importers import ImporterError
    from mfpose.data.importers.rosbag import import_rosbag

    if len(bags) < 2:
        fail("give at least one bag and the output folder")
    *inputs, out = bags
    try:
        s = import_rosbag(inputs, out, image_topic, object_name, pose_topic=pose_topic, tf_parent=tf_parent,
                          tf_child=tf_child, tolerance=tolerance, rounds=rounds, round_origin=round_origin,
                          seed=seed)  # fmt: skip
    except ImporterError as e:
        fail(str(e))
    for rnd, r in s["rounds"].items():
        console.print(f"round {rnd}: {r['frames']} frames, D = {', '.join(f'{v:.4f}' for v in r['D'])}", highlight=False)
    sk = s["skipped"]
    console.print(f"left out {sk['no_pose_within_tolerance']} images without a pose within {tolerance:g} s, "
                  f"{sk['outside_rounds']} outside the rounds, {sk['duplicate_stamp']} with a repeated stamp",
                  highlight=False)  # fmt: skip
    _import_report(s, out)


@import_app.command("folder")
def import_folder_cmd(
    images: Path = typer.Argument(..., help="Folder of images."),
    poses: Path = typer.Argument(..., help="CSV (or JSON) with columns image,x,y,z,qx,qy,qz,qw[,round,split,environment]."),
    out: Path = typer.Argument(..., help="New dataset folder to write."),
    object_name: str = typer.Option("object", "--object", help="Name of the object."),
    seed: int = typer.Option(0, help="Seed of the 75/10/15 split of rows without a split."),
) -> None:
    """Import a folder of images with a table of their label poses."""
    from mfpose.data.importers import ImporterError
    from mfpose.data.importers.folder import import_folder

    try:
        s = import_folder(images, poses, out, object_name=object_name, seed=seed)
    except ImporterError as e:
        fail(str(e))
    _import_report(s, out)


# ----------------------------------------------------------------------------- regress, evaluate (issue 5)
regress_app = typer.Typer(help="Train the pose Regressor (VGGSibs).", no_args_is_help=True)
app.add_typer(regress_app, name="regress")


@regress_app.command("train")
def regress_train(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder (created; an existing one is resumed)."),
    input: str = typer.Option("raw", help="raw images (the thesis' Baseline) or segmented ones."),
    segmented_dir: Optional[Path] = typer.Option(None, help="With --input segmented: the folder of segmented images."),
    loss: str = typer.Option("mse+quatdif", help="mse+mse or mse+quatdif."),
    object_name: str = typer.Option("mug", "--object", help="An object of the dataset, or 'all'."),
    backbone: str = typer.Option("efficientnet_lite0", help="efficientnet_lite0 or vgg16."),
    base_end: Optional[str] = typer.Option(None, help="Layer where the shared base ends (default per backbone)."),
    profile: str = typer.Option("cpu", help="Size profile: tiny, cpu or thesis."),
    split: str = typer.Option("thesis", help="thesis (the dataset's random split) or positions (hold out grid positions)."),
    architecture: str = typer.Option("vggsibs", help="vggsibs, or unified (the thesis' preliminary model)."),
    rotation_head: str = typer.Option("quat", help="quat (the thesis), 6d or 9d."),
    iterations: Optional[int] = typer.Option(None, help="Override the profile's iterations."),
    image_scale: Optional[float] = typer.Option(None, help="Resize images by this factor before the base."),
    weights: Optional[Path] = typer.Option(None, help="A local state dict for the backbone (e.g. VGG16 ImageNet)."),
    pretrained: bool = typer.Option(True, help="Start from ImageNet weights (--no-pretrained: random, trainable base)."),
    feature_cache: Optional[bool] = typer.Option(None, help="Train on cached base features of augmented copies."),
    orientation_crop: int = typer.Option(0, help="Feed the orientation sibling an object-centred crop of N x N px (0: off)."),
    crop_extent: float = typer.Option(0.30, help="Width of that crop in metres at the object's depth."),
    orientation_end: Optional[str] = typer.Option(None, help="An earlier base layer for the orientation sibling, e.g. stride8."),
    dropout: Optional[float] = typer.Option(None, help="Dropout probability of both siblings (thesis: 0.25)."),
    seed: int = typer.Option(0, help="Seed of initialisation, sampling and augmentation."),
    threads: int = typer.Option(2, help="torch threads."),
) -> None:
    """Train the Regressor on one object (or all) and evaluate it; resumes an interrupted run."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.config import RegressorConfig
    from mfpose.data.dataset import DatasetError
    from mfpose.regressor.train import RegressorError, train_regressor

    try:
        cfg = RegressorConfig.for_profile(
            profile, objects=object_name, input=input, segmented_dir=str(segmented_dir) if segmented_dir else None,
            loss=loss, backbone=backbone, base_end=base_end, split=split, architecture=architecture,
            rotation_head=rotation_head, iterations=iterations, image_scale=image_scale,
            weights=str(weights) if weights else None, pretrained=pretrained, feature_cache=feature_cache,
            orientation_crop=orientation_crop, crop_extent=crop_extent, orientation_end=orientation_end,
            dropout=dropout, seed=seed, threads=threads,
        )  # fmt: skip
        metrics = train_regressor(data, run, cfg)
    except (RegressorError, DatasetError, WeightsUnavailable, ValueError) as e:
        fail(str(e))
    if metrics:
        _print_pose_metrics(metrics)
        console.print(f"metrics: {run / 'metrics.json'}")


def _print_pose_metrics(metrics: dict) -> None:
    t = Table("split", "n", "cm mean", "cm median", "deg mean", "deg median", "5cm/5°", "10cm/10°", "baseline cm", "baseline deg",
              title="Pose errors (baseline: predict the training mean pose)")  # fmt: skip
    for split, m in metrics["splits"].items():
        b = metrics["mean_pose_baseline"].get(split, {})
        t.add_row(split, str(m["n"]), f"{m['position_cm_mean']:.2f}", f"{m['position_cm_median']:.2f}",
                  f"{m['orientation_deg_mean']:.2f}", f"{m['orientation_deg_median']:.2f}", f"{m['acc_5cm_5deg']:.2f}",
                  f"{m['acc_10cm_10deg']:.2f}", f"{b.get('position_cm_mean', float('nan')):.2f}",
                  f"{b.get('orientation_deg_mean', float('nan')):.2f}")  # fmt: skip
    console.print(t)


@app.command("evaluate")
def evaluate_cmd(
    run: Path = typer.Argument(..., help="A run folder with a trained Regressor."),
    data: Optional[Path] = typer.Option(None, help="Dataset to evaluate on (default: the one it was trained on)."),
) -> None:
    """Per-split pose errors, the mean-pose baseline, predictions.csv, plots; merged into RUN/metrics.json."""
    from mfpose.data.dataset import DatasetError
    from mfpose.evaluation.evaluate import evaluate_regressor
    from mfpose.regressor.train import RegressorError

    try:
        metrics = evaluate_regressor(run, data)
    except (RegressorError, DatasetError, FileNotFoundError) as e:
        fail(str(e))
    _print_pose_metrics(metrics)
    console.print(f"metrics: {run / 'metrics.json'}; predictions: {run / 'predictions.csv'}; plots: {run / 'plots'}")


# ----------------------------------------------------------------------------- label (issue 3)
label_app = typer.Typer(help="The Approximate Labeler: GAP-HiRes classifier, CAM + CSM, GrabCut masks.",
                        no_args_is_help=True)  # fmt: skip
app.add_typer(label_app, name="label")


@label_app.command("train")
def label_train_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder (the checkpoint goes to RUN/labeler/; resumes when present)."),
    setting: str = typer.Option("sol", help="sol: the object vs noclass; mol: every object + noclass."),
    object_name: Optional[str] = typer.Option(None, "--object", help="The object of the SOL setting."),
    backbone: Optional[str] = typer.Option(None, help="vgg16 or efficientnet_lite0 (default: the profile's)."),
    backbone_end: Optional[str] = typer.Option(None, help="Layer to cut the backbone at, e.g. stride16, conv5_3_hires."),
    weights: Optional[Path] = typer.Option(None, help="Local backbone weights file (a torchvision state dict)."),
    profile: str = typer.Option("cpu", help="Size profile: tiny (tests), cpu (this machine), thesis (the paper)."),
    iterations: Optional[int] = typer.Option(None, help="Training steps (default: the profile's)."),
    image_size: Optional[str] = typer.Option(None, help="HEIGHTxWIDTH of the classifier's input (default: the profile's)."),
    seed: int = typer.Option(0, help="Seed of sampling and augmentation."),
    threads: int = typer.Option(0, help="Torch CPU threads (0: torch's default)."),
) -> None:
    """Train the Labeler's GAP-HiRes classifier (resumes an interrupted run)."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.config import LabelerConfig, parse_image_size
    from mfpose.data.dataset import DatasetError
    from mfpose.labeler.classifier import LabelerError, train_labeler

    if threads:
        import torch

        torch.set_num_threads(threads)
    try:
        cfg = LabelerConfig.for_profile(
            profile, setting=setting.lower(), object=object_name, backbone=backbone, backbone_end=backbone_end,
            weights=str(weights) if weights else None, iterations=iterations, seed=seed,
            image_size=parse_image_size(image_size) if image_size else None,
        )  # fmt: skip
        r = train_labeler(data, run, cfg)
    except (LabelerError, DatasetError, WeightsUnavailable, ValueError) as e:
        fail(str(e))
    acc = ", ".join(f"{k} {v:.3f}" for k, v in r.accuracy.items() if v is not None)
    resumed = f" (resumed at step {r.resumed_from})" if r.resumed_from else ""
    console.print(f"trained {'/'.join(r.classes)} for {r.step} steps{resumed} in {r.seconds:.0f} s; backbone weights: "
                  f"{r.weights}; accuracy: {acc or '-'}", highlight=False)  # fmt: skip


@label_app.command("run")
def label_run_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder with a trained Labeler; masks go to RUN/masks/."),
    splits: Optional[str] = typer.Option(None, help="Comma-separated splits to label (default train,val,test)."),
    cam_class: Optional[str] = typer.Option(None, help="CAM/CSM of the 'top' class (thesis) or the frame's known 'label'."),
    full_resolution_cams: Optional[bool] = typer.Option(None, "--full-resolution-cams/--training-size-cams",
                                                        help="Run the classifier on the full image (x --cam-scale)."),
    cam_scale: Optional[float] = typer.Option(None, help="Scale of the image for full-resolution CAMs."),
    kinematic_prior: Optional[bool] = typer.Option(None, "--kinematic-prior/--no-kinematic-prior",
                                                   help="Restrict seeds near the object's projected position."),
    threads: int = typer.Option(0, help="Torch CPU threads (0: torch's default)."),
) -> None:
    """Write an approximate mask per image (Algorithm 1), resumable."""
    from mfpose.data.dataset import DatasetError
    from mfpose.labeler import label_dataset
    from mfpose.labeler.classifier import LabelerError

    if threads:
        import torch

        torch.set_num_threads(threads)
    overrides = dict(cam_class=cam_class, full_resolution_cams=full_resolution_cams, cam_scale=cam_scale,
                     kinematic_prior=kinematic_prior)  # fmt: skip
    try:
        s = label_dataset(run, data, [x.strip() for x in splits.split(",") if x.strip()] if splits else None, overrides)
    except (LabelerError, DatasetError, ValueError) as e:
        fail(str(e))
    console.print(f"labelled {s['frames']} images of {', '.join(s['splits'])} into {run / 'masks'}: "
                  f"{s['fallback_to_foreground']} fell back to the foreground model, {s['empty_masks']} empty",
                  highlight=False)  # fmt: skip


@label_app.command("figure")
def label_figure_cmd(
    run: Path = typer.Argument(..., help="Run folder with a trained Labeler."),
    frame_id: str = typer.Argument(..., help="frame_id of the image (see frames.csv)."),
    out: Path = typer.Option(..., "--out", help="Figure to write (PNG, PDF, JPEG)."),
    data: Optional[Path] = typer.Option(None, help="Dataset folder (default: the one the Labeler was trained on)."),
) -> None:
    """Write the thesis' 12-panel Appendix A figure of Algorithm 1 for one image."""
    from mfpose.data.dataset import Dataset, DatasetError
    from mfpose.labeler import label_frame
    from mfpose.labeler.classifier import LabelerError, load_model
    from mfpose.labeler.figure import write_figure

    try:
        model, cfg, state = load_model(run)
        ds = Dataset.load(data or state["data"])
        frame = next((f for f in ds.frames if f.frame_id == frame_id), None)
        if frame is None:
            fail(f"{ds.root / 'frames.csv'}: no frame with frame_id {frame_id!r}")
        lab = label_frame(model, cfg, ds, frame)
        top = model.classes[lab.saliency.top]
        write_figure(out, lab.image, lab.result, f"{frame_id}: top class {top} ({lab.saliency.probs.max():.2f})")
    except (LabelerError, DatasetError) as e:
        fail(str(e))
    console.print(f"wrote {out}")


@label_app.command("evaluate")
def label_evaluate_cmd(
    data: Path = typer.Argument(..., help="Dataset folder with gt_masks/ (simulated data)."),
    run: Path = typer.Argument(..., help="Run folder with the Labeler's masks."),
) -> None:
    """Mean IoU of the approximate and the CAM-only masks; merges labeler_iou and cam_iou into RUN/metrics.json."""
    from mfpose.data.dataset import DatasetError
    from mfpose.labeler.classifier import LabelerError
    from mfpose.labeler.evaluate import evaluate_labeler

    try:
        m = evaluate_labeler(data, run)
    except (LabelerError, DatasetError) as e:
        fail(str(e))
    t = Table("split", "object", "environment", "n", "mask IoU", "CAM-only IoU", title="Labeler")
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    for split, s in m["labeler"]["splits"].items():
        for obj, o in s["objects"].items():
            for env, e in o["environments"].items():
                t.add_row(split, obj, env, str(e["n"]), f(e["iou"]), f(e["cam_iou"]))
    console.print(t)
    console.print(f"labeler_iou {f(m['labeler_iou'])}, cam_iou {f(m['cam_iou'])} (train) -> {run / 'metrics.json'}")


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted; finished work is saved, run the same command again to resume")
        sys.exit(130)


if __name__ == "__main__":
    main()
