"""The ``mfpose`` command line: one sub-command group per stage, no logic beyond parsing and printing."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Literal

import typer
from rich.console import Console
from rich.table import Column, Table

from mfpose.config import (
    Architecture,
    Backbone,
    CamClass,
    CamVersus,
    CollectConfig,
    LabelerConfig,
    Loss,
    MaskSource,
    OrientationInit,
    PipelineConfig,
    PipelineProfile,
    Profile,
    RegressorConfig,
    RegressorInput,
    RegressorSplit,
    RotationHead,
    SegmenterConfig,
    SegmenterModel,
    Setting,
    parse_image_size,
)

app = typer.Typer(
    help="Learn to track the 6-DoF pose of an unseen object from RGB, with no 3D model and no labels.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
collect_app = typer.Typer(help="Collect a dataset.", no_args_is_help=True)
data_app = typer.Typer(help="Check and look at datasets.", no_args_is_help=True)
app.add_typer(collect_app, name="collect")
app.add_typer(data_app, name="data")
console = Console()
err = Console(stderr=True, soft_wrap=True)  # one sentence stays one line, for people and for grep


def fail(message: str, code: int = 1) -> None:
    """Print one clear sentence and exit non-zero (no traceback for bad input)."""
    from rich.markup import escape

    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False)  # a message's [brackets] are text
    raise typer.Exit(code)


# Options that set a config field default to None, so that the config (its profile) decides: a default
# restated here would override the profile (``regress train --profile thesis`` trained efficientnet).
def threads_option(default: int | None = None) -> typer.models.OptionInfo:
    return typer.Option(default, min=1, help="torch CPU threads" + ("" if default else " (default: torch's)") + ".")


def _image_size(value: str | None) -> tuple[int, int] | None:
    try:
        return None if value is None else parse_image_size(value)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


def _names(value: str | None) -> list[str] | None:
    """``"a, b"`` -> ``["a", "b"]``; an empty list is refused."""
    if value is None:
        return None
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise typer.BadParameter(f"{value!r} names nothing; give comma-separated names")
    return names


def _gate(value: str | None) -> tuple[float, float] | None:
    try:
        gate = None if value is None else tuple(float(v) for v in value.split(","))
    except ValueError:
        gate = ()
    if gate is not None and (len(gate) != 2 or min(gate) <= 0):
        raise typer.BadParameter(f"{value!r} must be two positive numbers CM,DEG, e.g. 5,20")
    return gate


def image_size_option(help: str) -> typer.models.OptionInfo:
    return typer.Option(None, callback=_image_size, help=help)


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)


@contextlib.contextmanager
def writing(folder: Path):
    """Hold ``folder``'s lock while a command writes it (created now, so an unwritable path fails before
    any work): a second writer is refused with a sentence naming the first."""
    from mfpose.io import FolderInUse, folder_lock

    try:
        with folder_lock(folder):
            yield
    except FolderInUse as e:
        fail(str(e))


OBJECTS_OPTION = typer.Option(
    None, callback=_names, help="Comma-separated objects (the simulator has mug, pitcher, remote; default: all three)."
)
IMAGE_SIZE_OPTION = image_size_option("HEIGHTxWIDTH of the simulated camera's images (default 240x427).")
SEED_OPTION = typer.Option(None, help="Seed of everything random: grid rotations, splits, textures, noise (default 0).")
GRID_OPTION = typer.Option(None, help="POSITIONSxROTATIONS of the conical target grid (default 27x9).")
ROTATION_RANGE_OPTION = typer.Option(None, help="Bound of each Euler angle of the target rotations (deg, default 40).")
HZ_OPTION = typer.Option(
    None, help="Continuous mode: record at this rate while moving (default 0: one frame per target)."
)
ROBOT_OPTION = typer.Option(
    "mfpose.data.sim:SimRobot",
    help="The robot, as package.module:Name (mfpose.robot.adapters.ur:URArm, ...franka:FrankaArm, your own).",
)
ROBOT_OPTIONS_OPTION = typer.Option(
    None, "--robot-option", help="NAME=VALUE for the robot (host=IP, origin=x,y,z,qx,qy,qz,qw, grasps=FILE, ...)."
)
CAMERA_OPTION = typer.Option(
    None, help="opencv[:INDEX], realsense[:SERIAL] or package.module:Name (default: the robot's own camera)."
)
CAMERA_OPTIONS_OPTION = typer.Option(
    None, "--camera-option", help="NAME=VALUE for the camera (calibration=FILE with K and camera_to_robot, ...)."
)
TRAINING_GRASPS_OPTION = typer.Option(
    None, help="Distinct grasps over the training rounds (default 2; test2's grasp is never one)."
)
TRAINING_ENVIRONMENTS_OPTION = typer.Option(
    None, help="Training settings: the wall and up to 4 turned, re-textured variants (default 1; never the room)."
)
TARGETS_PER_ROUND_OPTION = typer.Option(
    None, help="A seeded subset of the grid's targets per training round, to hold the robot time (default all)."
)
NOCLASS_GRASPS_OPTION = typer.Option(
    None,
    "--noclass-grasps/--noclass-open",
    help="Noclass rounds with the empty gripper as each object's grasp holds it, sharing the targets "
    "(default: one open-gripper round per setting).",
)
WORKSPACE_OPTION = typer.Option(
    None, help="xmin,xmax,ymin,ymax,zmin,zmax (m, robot frame): refuse targets outside this box."
)


def _collect_config(**settings) -> CollectConfig:
    return CollectConfig(**{k: v for k, v in settings.items() if v is not None})


@collect_app.command("sim")
def collect_sim_cmd(
    out: Path = typer.Argument(..., help="Dataset folder to write (or to resume)."),
    objects: str | None = OBJECTS_OPTION,
    image_size: str | None = IMAGE_SIZE_OPTION,
    seed: int | None = SEED_OPTION,
    grid: str | None = GRID_OPTION,
    backgrounds: Path | None = typer.Option(None, help="Photos texturing the 'wall' environment (rounds 1-2)."),
    test2_backgrounds: Path | None = typer.Option(None, help="Photos texturing the 'room' environment (test2)."),
    rotation_range: float | None = ROTATION_RANGE_OPTION,
    noise_d_mm: float | None = typer.Option(None, help="Std of the object's placement error at O (mm), corrupting D."),
    noise_d_deg: float | None = typer.Option(None, help="Std of the placement rotation error (deg)."),
    noise_e_mm: float | None = typer.Option(None, help="Std of the recorded end-effector position noise (mm)."),
    noise_e_deg: float | None = typer.Option(None, help="Std of the recorded end-effector rotation noise (deg)."),
    hz: float | None = HZ_OPTION,
    training_grasps: int | None = TRAINING_GRASPS_OPTION,
    training_environments: int | None = TRAINING_ENVIRONMENTS_OPTION,
    targets_per_round: int | None = TARGETS_PER_ROUND_OPTION,
    noclass_grasps: bool | None = NOCLASS_GRASPS_OPTION,
    extra_objects: int | None = typer.Option(
        None,
        min=0,
        help="A multi-object test set: this many of the other objects stand on a table in view in every round "
        "(extras.csv, gt_objects/; default 0).",
    ),
    robot_masks: bool | None = typer.Option(
        None,
        "--robot-masks/--no-robot-masks",
        help="Also write the robot's visible pixels of every frame to gt_robot/ (evaluation only; default off).",
    ),
    workers: int | None = typer.Option(None, min=1, help="Parallel simulator processes (default: one per CPU core)."),
) -> None:
    """Simulate the thesis' collection protocol with a Panda arm and write a dataset (resumable)."""
    from mfpose.data.sim import CollectionError
    from mfpose.robot import RobotError, collect_sim

    try:
        cfg = _collect_config(
            objects=objects,
            image_size=image_size,
            seed=seed,
            grid=grid,
            rotation_range_deg=rotation_range,
            backgrounds=str(backgrounds) if backgrounds else None,
            test2_backgrounds=str(test2_backgrounds) if test2_backgrounds else None,
            noise_d_mm=noise_d_mm,
            noise_d_deg=noise_d_deg,
            noise_e_mm=noise_e_mm,
            noise_e_deg=noise_e_deg,
            hz=hz,
            training_grasps=training_grasps,
            training_environments=training_environments,
            targets_per_round=targets_per_round,
            noclass_grasps=noclass_grasps,
            extra_objects=extra_objects,
            robot_masks=robot_masks,
        )
        with writing(out):
            ds = collect_sim(cfg, out, workers=workers)
    except (CollectionError, RobotError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    _print_collection(ds, out)


def _grasp_cell(grasp: str | None, hand: str | None) -> str:
    """A round's grasp in a table: its name, the object a noclass round's empty gripper copies, or -."""
    return grasp or (f"empty, as the {hand}'s" if hand else "-")


def _print_collection(ds, out: Path) -> None:
    from mfpose.robot import collection_summary

    rounds = Table("object", "round", "environment", "grasp", "reached", "IK failures", title="Rounds")
    for r in ds.rounds:
        grasp = _grasp_cell(r.grasp, r.extra.get("hand"))
        rounds.add_row(r.object, str(r.round), r.environment, grasp, str(r.reached), str(r.ik_failures))
    console.print(rounds)
    _print_summary(collection_summary(ds))
    console.print(f"wrote {len(ds.frames)} frames to {out}")


def _hardware(robot: str, robot_options: list[str] | None, camera: str | None, camera_options: list[str] | None):
    from mfpose.robot import Hardware, load_driver, parse_options

    return Hardware(
        load_driver(robot, "--robot"),
        parse_options(robot_options, "--robot-option"),
        robot_spec=robot,
        camera_spec=camera,
        camera_options=parse_options(camera_options, "--camera-option"),
    )


def _operator(yes: bool):
    """The operator's prompt: a line to confirm with Enter (``--yes``: confirmed at once, said on the terminal)."""

    def ask(message: str) -> None:
        if yes:
            console.print(f"operator: {message} (--yes: going on)", highlight=False, markup=False)
            return
        typer.prompt(
            f"{message} Press Enter when done (Ctrl-C stops; the round is redone on resume)",
            default="",
            show_default=False,
            prompt_suffix=" ",
        )

    return ask


@collect_app.command("robot")
def collect_robot_cmd(
    out: Path = typer.Argument(..., help="Dataset folder to write (or to resume)."),
    robot: str = ROBOT_OPTION,
    robot_option: list[str] | None = ROBOT_OPTIONS_OPTION,
    camera: str | None = CAMERA_OPTION,
    camera_option: list[str] | None = CAMERA_OPTIONS_OPTION,
    objects: str | None = OBJECTS_OPTION,
    image_size: str | None = IMAGE_SIZE_OPTION,
    seed: int | None = SEED_OPTION,
    grid: str | None = GRID_OPTION,
    rotation_range: float | None = ROTATION_RANGE_OPTION,
    hz: float | None = HZ_OPTION,
    training_grasps: int | None = TRAINING_GRASPS_OPTION,
    training_environments: int | None = TRAINING_ENVIRONMENTS_OPTION,
    targets_per_round: int | None = TARGETS_PER_ROUND_OPTION,
    noclass_grasps: bool | None = NOCLASS_GRASPS_OPTION,
    workspace: str | None = WORKSPACE_OPTION,
    dry_run: bool = typer.Option(
        False, "--dry-run", help="Print the plan and plot the targets to OUT/plan/; connect to nothing, move nothing."
    ),
    yes: bool = typer.Option(False, "--yes", help="Answer every operator prompt at once (scripted or simulated rigs)."),
    workers: int | None = typer.Option(None, min=1, help="Parallel processes, for a simulated robot only."),
) -> None:
    """Run the thesis' collection protocol on a robot and camera named by import path; write a dataset (resumable)."""
    from mfpose.data.sim import CollectionError
    from mfpose.robot import RobotError, Workspace, collect

    try:
        cfg = _collect_config(
            objects=objects,
            image_size=image_size,
            seed=seed,
            grid=grid,
            rotation_range_deg=rotation_range,
            hz=hz,
            training_grasps=training_grasps,
            training_environments=training_environments,
            targets_per_round=targets_per_round,
            noclass_grasps=noclass_grasps,
        )
        hardware = _hardware(robot, robot_option, camera, camera_option)
        box = None if workspace is None else Workspace.parse(workspace)
        if dry_run:
            _write_plan(out / "plan", cfg, hardware, box)
            return
        with writing(out):
            ds = collect(cfg, out, hardware, workers=workers, ask=_operator(yes), workspace=box)
    except (CollectionError, RobotError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    except KeyboardInterrupt:
        fail(f"interrupted: the finished rounds are saved in {out}; run the same command again to resume")
    _print_collection(ds, out)


def _write_plan(out: Path, cfg: CollectConfig, hardware, box) -> None:
    from mfpose.robot.plan import StaticSetup, plan_summary, write_plan
    from mfpose.robot.protocol import plan_rounds

    setup = StaticSetup(cfg, hardware)
    plans = plan_rounds(
        cfg.objects, setup.grasp_names, cfg.training_grasps, cfg.training_environments, cfg.noclass_grasps
    )
    with writing(out):
        doc = write_plan(out, cfg, setup.camera, plans, setup.origins, box)
    t = Table("object", "round", "setting", "grasp", "split", title="Plan")
    for r in doc["rounds"]:
        t.add_row(r["object"], str(r["round"]), r["environment"], _grasp_cell(r["grasp"], r.get("hand")), r["split"])
    console.print(t)
    console.print(f"{plan_summary(doc)}\nwrote {out / 'targets.csv'}, {out / 'plan.json'}, {out / 'targets.png'}")


@collect_app.command("plan")
def collect_plan_cmd(
    out: Path = typer.Argument(..., help="Folder for targets.csv, plan.json and targets.png."),
    robot: str = ROBOT_OPTION,
    robot_option: list[str] | None = ROBOT_OPTIONS_OPTION,
    camera_option: list[str] | None = CAMERA_OPTIONS_OPTION,
    objects: str | None = OBJECTS_OPTION,
    image_size: str | None = IMAGE_SIZE_OPTION,
    seed: int | None = SEED_OPTION,
    grid: str | None = GRID_OPTION,
    rotation_range: float | None = ROTATION_RANGE_OPTION,
    training_grasps: int | None = TRAINING_GRASPS_OPTION,
    training_environments: int | None = TRAINING_ENVIRONMENTS_OPTION,
    workspace: str | None = WORKSPACE_OPTION,
) -> None:
    """Write the protocol's targets (per round, robot frame) for your own motion stack; moves nothing."""
    from mfpose.data.sim import CollectionError
    from mfpose.robot import RobotError, Workspace

    try:
        cfg = _collect_config(
            objects=objects,
            image_size=image_size,
            seed=seed,
            grid=grid,
            rotation_range_deg=rotation_range,
            training_grasps=training_grasps,
            training_environments=training_environments,
        )
        box = None if workspace is None else Workspace.parse(workspace)
        _write_plan(out, cfg, _hardware(robot, robot_option, None, camera_option), box)
    except (CollectionError, RobotError, ValueError, FileNotFoundError) as e:
        fail(str(e))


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
    from mfpose.data.dataset import Dataset
    from mfpose.data.schema import SPLITS
    from mfpose.data.validate import validate_dataset

    problems = validate_dataset(root, check_images=not skip_images)
    if problems:
        for p in problems[:200]:
            err.print(f"- {p}", highlight=False, soft_wrap=True)
        if len(problems) > 200:
            err.print(f"... and {len(problems) - 200} more", highlight=False)
        fail(f"{root}: {len(problems)} problem{'s' if len(problems) > 1 else ''}")
    ds = Dataset.load(root)
    counts = {s: len(ds.select(s)) for s in SPLITS}
    console.print(
        f"{root}: valid, {len(ds.frames)} frames (" + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + ")"
    )


@data_app.command("show")
def data_show(
    root: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Option(..., "--out", help="Contact sheet to write (PNG or JPEG)."),
    n: int = typer.Option(48, min=1, help="Number of frames, spread over objects and rounds."),
    columns: int = typer.Option(8, min=1, help="Thumbnails per row."),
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
    out: Path = typer.Option(Path("demo_run"), help="Folder for the demo's dataset, runs and report."),
    seed: int = typer.Option(0, help="Seed of the simulated collection and of training."),
    profile: PipelineProfile = typer.Option(
        "demo", help="Size profile of the pipeline (demo: minutes on 2 CPU cores)."
    ),
    object_name: str = typer.Option("mug", "--object", help="The object to learn (SOL): mug, pitcher or remote."),
    loss: Loss = typer.Option("mse+quatdif", help="The Regressor's loss."),
) -> None:
    """Collect a small simulated dataset, run the pipeline as Baseline and Segmented (refined with the object model
    it builds), write the report; print the errors, and the Segmented run's as the object held in the gripper."""
    from mfpose.data.contact_sheet import write_contact_sheet
    from mfpose.data.sim import CollectionError
    from mfpose.data.validate import validate_dataset
    from mfpose.evaluation.evaluate import merge_metrics
    from mfpose.evaluation.report import write_report
    from mfpose.experiments import Experiment, run_experiments
    from mfpose.pipeline import stage_errors
    from mfpose.robot import RobotError, collect_sim, collection_summary

    with writing(out):
        data = out / "data"
        try:
            ds = collect_sim(CollectConfig(grid="9x4", seed=seed), data)
        except (CollectionError, RobotError) as e:
            fail(str(e))
        problems = validate_dataset(data)
        if problems:
            fail(f"the demo dataset is invalid: {problems[0]}")
        _print_summary(collection_summary(ds))
        sheet = write_contact_sheet(ds, out / "contact_sheet.png", n=42, columns=7)
        console.print(f"dataset: {data} ({len(ds.frames)} frames, valid)\ncontact sheet: {sheet}")
        grid = [Experiment("sol", object_name, inp, loss) for inp in ("baseline", "segmented")]
        try:
            summary = run_experiments(
                data, out, grid, PipelineConfig(profile=profile, seed=seed, refine=True), grid="demo", log=_log
            )
            segmented = out / grid[1].run
            held = {}
            if (segmented / "stages" / "evaluate.json").is_file():
                held = merge_metrics(segmented, {"held": _held_metrics(ds, segmented, True)})["held"]["splits"]
            report = write_report(out)
        except stage_errors() as e:
            fail(str(e))
    _print_headline(summary, held)
    console.print(f"report: {report['html']} (and {report['markdown']})")


def _log(line: str) -> None:
    console.print(line, highlight=False)


def _print_headline(summary: dict, held: dict | None = None) -> None:
    """Test and test2 errors of each finished experiment (its refined poses too, where it refined), of the ``held``
    poses (per split, :func:`~mfpose.tracker.held.evaluate_held`) and of the mean-pose baseline."""
    from mfpose.evaluation.tables import name, with_refined

    splits = ("test", "test2")
    t = Table(
        "experiment",
        *(f"{s} {u}" for s in splits for u in ("cm", "deg")),
        title="Mean errors next to the mean-pose baseline (predict the training mean pose)",
    )
    done = with_refined(summary["experiments"])

    def cells(d: dict) -> list[str]:
        return [
            f"{d[s][k]:.2f}" if s in d else "-" for s in splits for k in ("position_cm_mean", "orientation_deg_mean")
        ]

    for r in done:
        t.add_row(f"{name(r['input'])} ({name(r['setting'])} {r['object']}, {name(r['loss'])})", *cells(r["splits"]))
    if held:
        t.add_row("Segmented + refined, held in the gripper (--held)", *cells(held))
    for obj in dict.fromkeys(r["object"] for r in done):
        t.add_row(
            f"mean-pose baseline ({obj})", *cells(next(r for r in done if r["object"] == obj)["mean_pose_baseline"])
        )
    console.print(t)


# ----------------------------------------------------------------------------- import (issue 8)
import_app = typer.Typer(
    help="Import real data (BOP scenes, ROS bags, a folder of images) as a dataset.", no_args_is_help=True
)
app.add_typer(import_app, name="import")


def _import_report(summary: dict, out: Path) -> None:
    splits = ", ".join(f"{k} {v}" for k, v in summary["splits"].items() if v)
    console.print(f"wrote {summary['frames']} frames of {summary['object']} to {out} ({splits})")


@import_app.command("bop")
def import_bop_cmd(
    scene_dir: Path = typer.Argument(
        ..., help="A BOP scene folder (scene_gt.json, scene_camera.json, rgb/) or a folder of scenes."
    ),
    out: Path = typer.Argument(..., help="New dataset folder to write."),
    object_id: int = typer.Option(..., "--object", help="BOP obj_id of the object to import."),
    models: Path | None = typer.Option(
        None, help="BOP models folder (models_info.json, obj_*.ply): diameter, points, masks."
    ),
    min_visible: float = typer.Option(0.1, min=0, max=1, help="Leave out frames whose visib_fract is below this."),
    seed: int = typer.Option(0, help="Seed of the 75/10/15 split."),
    split_by: str = typer.Option(
        "random",
        "--split",
        "--split-by",
        help="random (75/10/15 over frames), scene (whole scenes), alternate (even frames train, odd test) or "
        "blocks:K (K contiguous blocks of the sequence, even ones train, odd ones test).",
    ),
    rotation_tolerance: float = typer.Option(1e-2, min=0, help="Largest |singular value - 1| of cam_R_m2c accepted."),
    masks: Literal["none", "dataset", "rendered"] = typer.Option(
        "none",
        help="Training masks: none (mfpose's posed Labeler makes them, model-free), dataset (the scene's "
        "mask_visib) or rendered (the mesh's silhouettes; uses the CAD model).",
    ),
) -> None:
    """Import one object of a BOP scene: its pose in the camera is the label."""
    from mfpose.data.importers import ImporterError
    from mfpose.data.importers.bop import import_bop

    try:
        s = import_bop(
            scene_dir,
            out,
            object_id,
            models=models,
            min_visible=min_visible,
            seed=seed,
            split_by=split_by,
            rotation_tolerance=rotation_tolerance,
            masks=masks,
        )
    except ImporterError as e:
        fail(str(e))
    for scene, c in s["skipped"].items():
        console.print(
            f"scene {scene}: {c['images']} images, left out {c['without_object']} without the object, "
            f"{c['several_instances']} with several instances, {c['below_min_visible']} below "
            f"--min-visible {min_visible:g}; rotations off orthonormal by up to "
            f"{c.get('max_rotation_deviation', 0):.2g}",
            highlight=False,
        )
        fixed = c.get("reorthonormalised", [])
        if fixed:
            console.print(
                f"scene {scene}: {len(fixed)} rotations off orthonormal by more than 1e-3 were projected onto "
                f"SO(3): images {', '.join(map(str, fixed))}",
                highlight=False,
            )
    if s["gt_masks"]:
        console.print(f"gt_masks: {s['gt_masks']}", highlight=False)
    _import_report(s, out)


@import_app.command("rosbag")
def import_rosbag_cmd(
    bags: list[Path] = typer.Argument(..., help="Bag files (ROS 1 .bag) or folders (ROS 2), then the output folder."),
    image_topic: str = typer.Option(..., help="sensor_msgs/Image or CompressedImage topic."),
    object_name: str = typer.Option(..., "--object", help="Name of the object held."),
    pose_topic: str | None = typer.Option(None, help="geometry_msgs/PoseStamped topic of the end effector."),
    tf_parent: str | None = typer.Option(None, help="TF frame the end effector is expressed in (e.g. base_link)."),
    tf_child: str | None = typer.Option(None, help="TF frame of the end effector."),
    tolerance: float = typer.Option(0.02, min=0, help="Largest image-to-pose time difference (s)."),
    rounds: str | None = typer.Option(
        None, help="Rounds as time ranges 't0-t1,t2-t3' (s since the bag start); default one per bag."
    ),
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
        s = import_rosbag(
            inputs,
            out,
            image_topic,
            object_name,
            pose_topic=pose_topic,
            tf_parent=tf_parent,
            tf_child=tf_child,
            tolerance=tolerance,
            rounds=rounds,
            round_origin=round_origin,
            seed=seed,
        )
    except ImporterError as e:
        fail(str(e))
    for rnd, r in s["rounds"].items():
        console.print(
            f"round {rnd}: {r['frames']} frames, D = {', '.join(f'{v:.4f}' for v in r['D'])}", highlight=False
        )
    sk = s["skipped"]
    console.print(
        f"left out {sk['no_pose_within_tolerance']} images without a pose within {tolerance:g} s, "
        f"{sk['outside_rounds']} outside the rounds, {sk['duplicate_stamp']} with a repeated stamp",
        highlight=False,
    )
    _import_report(s, out)


@import_app.command("folder")
def import_folder_cmd(
    images: Path = typer.Argument(..., help="Folder of images."),
    poses: Path = typer.Argument(
        ..., help="CSV (or JSON) with columns image,x,y,z,qx,qy,qz,qw[,round,split,environment]."
    ),
    out: Path = typer.Argument(..., help="New dataset folder to write."),
    object_name: str = typer.Option("object", "--object", help="Name of the object."),
    seed: int = typer.Option(0, help="Seed of the 75/10/15 split of rows without a split."),
    plan: Path | None = typer.Option(
        None,
        help="A folder of `mfpose collect plan` with each round's D filled in: POSES then has "
        "image,object,round,ee_x..ee_qw (E per image) and labels are computed from E, D and O.",
    ),
) -> None:
    """Import a folder of images with a table of their label poses (or of their E, with --plan)."""
    from mfpose.data.importers import ImporterError
    from mfpose.data.importers.folder import import_folder
    from mfpose.data.importers.planned import import_planned

    try:
        if plan is not None:
            s = import_planned(plan, images, poses, out, seed=seed)
        else:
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
    input: RegressorInput | None = typer.Option(
        None, case_sensitive=False, help="raw images (the thesis' Baseline, default) or segmented ones."
    ),
    segmented_dir: Path | None = typer.Option(None, help="With --input segmented: the folder of segmented images."),
    paste_backgrounds: Path | None = typer.Option(
        None, help="Train on the segmented images pasted on random crops of these photos; run on raw ones."
    ),
    paste_masks: Path | None = typer.Option(
        None,
        help="With --paste-backgrounds: masks <image path>.png cutting the objects out (default: non-black pixels).",
    ),
    loss: Loss | None = typer.Option(None, case_sensitive=False, help="The loss (default mse+quatdif)."),
    object_name: str | None = typer.Option(None, "--object", help="An object of the dataset, or 'all' (default mug)."),
    backbone: Backbone | None = typer.Option(
        None, case_sensitive=False, help="The shared base (default: the profile's)."
    ),
    base_end: str | None = typer.Option(None, help="Layer where the shared base ends (default per backbone)."),
    profile: Profile = typer.Option("cpu", help="Size profile."),
    split: RegressorSplit | None = typer.Option(
        None,
        case_sensitive=False,
        help="thesis (the dataset's random split, default) or positions (hold out grid positions).",
    ),
    architecture: Architecture | None = typer.Option(
        None, case_sensitive=False, help="vggsibs (default), or unified (the thesis' preliminary model)."
    ),
    rotation_head: RotationHead | None = typer.Option(
        None, case_sensitive=False, help="quat (the thesis, default), 6d or 9d."
    ),
    iterations: int | None = typer.Option(None, help="Training steps (default: the profile's)."),
    lr_final_fraction: float | None = typer.Option(
        None, help="Decay both learning rates exponentially to this fraction of themselves (default 1: constant)."
    ),
    image_scale: float | None = typer.Option(None, help="Resize images by this factor before the base (default 1)."),
    weights: Path | None = typer.Option(None, help="A local state dict for the backbone (e.g. VGG16 ImageNet)."),
    pretrained: bool | None = typer.Option(
        None,
        "--pretrained/--no-pretrained",
        help="Start from ImageNet weights (default), or random ones with a trainable base.",
    ),
    feature_cache: bool | None = typer.Option(
        None,
        "--feature-cache/--no-feature-cache",
        help="Train on cached base features of augmented copies (default: the profile's).",
    ),
    augment_copies: int | None = typer.Option(
        None, min=1, help="How many augmented copies of each image the feature cache holds (cpu profile: 4)."
    ),
    orientation_crop: int | None = typer.Option(
        None, help="Feed the orientation sibling an object-centred crop of N x N px (default 0: off)."
    ),
    crop_extent: float | None = typer.Option(
        None, help="Width of that crop in metres at the object's depth (default 0.30)."
    ),
    crop_jitter: float | None = typer.Option(
        None,
        help="Training: shift that crop by up to this fraction of its width and scale it by 1 ± it (default 0.10).",
    ),
    orientation_end: str | None = typer.Option(
        None, help="An earlier base layer for the orientation sibling, e.g. stride8."
    ),
    allocentric: bool | None = typer.Option(
        None,
        "--allocentric/--no-allocentric",
        help="With --orientation-crop: learn rotations along each object's viewing ray (default: off).",
    ),
    dropout: float | None = typer.Option(None, help="Dropout probability of both siblings (thesis: 0.25)."),
    rotate_deg: float | None = typer.Option(
        None, help="Turn each augmented copy about the principal point by up to this many degrees, labels exactly."
    ),
    pan_tilt_deg: float | None = typer.Option(
        None,
        help="Pan and tilt the camera of each augmented copy by up to this many degrees each (a homography), "
        "labels exactly.",
    ),
    zoom: float | None = typer.Option(
        None,
        help="Show the object of each augmented copy up to 1 + ZOOM times nearer or farther along its ray, "
        "labels with it (first order).",
    ),
    camera_effects: float | None = typer.Option(
        None, help="Real photographs: blur, noise, JPEG and lighting, each with this probability (default 0)."
    ),
    occluders: int | None = typer.Option(
        None, help="Real clutter: up to this many patches of other frames pasted over the object (default 0)."
    ),
    rendered_views: Path | None = typer.Option(
        None, help="Also train on these renders of the object model (the folder `mfpose model views` wrote)."
    ),
    orientation_init: OrientationInit | None = typer.Option(
        None,
        case_sensitive=False,
        help="mean: the rotation head starts at the training mean rotation (default); random: the thesis' start.",
    ),
    heads: int | None = typer.Option(
        None, min=1, help="An ensemble of this many sibling pairs on the one base; the pose is their mean (default 1)."
    ),
    members: int | None = typer.Option(
        None,
        min=1,
        help="Train this many runs apart (seeds seed, seed+1, ...) in RUN/members and merge them (default 1).",
    ),
    seed: int | None = typer.Option(None, help="Seed of initialisation, sampling and augmentation (default 0)."),
    threads: int | None = threads_option(),
) -> None:
    """Train the Regressor on one object (or all) and evaluate it; resumes an interrupted run."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.data.dataset import DatasetError
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.predict import RegressorError
    from mfpose.regressor.train import train_regressor

    try:
        cfg = RegressorConfig.for_profile(
            profile,
            objects=object_name,
            input=input,
            segmented_dir=str(segmented_dir) if segmented_dir else None,
            paste_backgrounds=str(paste_backgrounds) if paste_backgrounds else None,
            paste_masks=str(paste_masks) if paste_masks else None,
            loss=loss,
            backbone=backbone,
            base_end=base_end,
            split=split,
            architecture=architecture,
            rotation_head=rotation_head,
            iterations=iterations,
            lr_final_fraction=lr_final_fraction,
            image_scale=image_scale,
            weights=str(weights) if weights else None,
            pretrained=pretrained,
            feature_cache=feature_cache,
            augment_copies=augment_copies,
            orientation_crop=orientation_crop,
            crop_extent=crop_extent,
            crop_jitter=crop_jitter,
            orientation_end=orientation_end,
            allocentric=allocentric,
            dropout=dropout,
            rotate_deg=rotate_deg,
            pan_tilt_deg=pan_tilt_deg,
            zoom=zoom,
            camera_effects=camera_effects,
            occluders=occluders,
            rendered_views=str(rendered_views) if rendered_views else None,
            orientation_init=orientation_init,
            heads=heads,
            members=members,
            seed=seed,
            threads=threads,
        )
        with writing(run):
            trained = train_regressor(data, run, cfg)
            metrics = evaluate_regressor(trained, data) if trained else None  # DDP: rank 0 evaluates
    except (RegressorError, DatasetError, WeightsUnavailable, ValueError) as e:
        fail(str(e))
    if metrics:
        _print_pose_metrics(metrics)
        console.print(f"metrics: {run / 'metrics.json'}")


@regress_app.command("merge")
def regress_merge(
    out: Path = typer.Argument(..., help="Run folder for the merged Regressor (new)."),
    runs: list[Path] = typer.Argument(..., help="Two or more Regressor runs on the same base, siblings and crop."),
    threads: int | None = threads_option(),
) -> None:
    """Merge Regressors trained apart (other seeds, other data) into one model whose pose is their mean,
    and evaluate it; the tracker and exports run it like any Regressor."""
    from mfpose.data.dataset import DatasetError
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.merge import merge_regressors
    from mfpose.regressor.predict import RegressorError

    _set_threads(threads)
    try:
        with writing(out):
            metrics = evaluate_regressor(merge_regressors(runs, out))
    except (RegressorError, DatasetError) as e:
        fail(str(e))
    _print_pose_metrics(metrics)
    console.print(f"{len(runs)} runs merged; metrics: {out / 'metrics.json'}")


def _print_pose_metrics(metrics: dict, title: str = "Pose errors (mean pose: predict the training mean pose)") -> None:
    # the mean pose in rows of its own, not columns: ten columns do not fit an 80-column terminal whole
    t = Table(
        Column("split", no_wrap=True),
        "n",
        "cm mean",
        "cm median",
        "deg mean",
        "deg median",
        "5 cm 5°",
        "10 cm 10°",
        title=title,
    )
    for split, m in metrics["splits"].items():
        t.add_row(
            split,
            str(m["n"]),
            *(f"{m[k]:.2f}" for k in ("position_cm_mean", "position_cm_median", "orientation_deg_mean")),
            *(f"{m[k]:.2f}" for k in ("orientation_deg_median", "acc_5cm_5deg", "acc_10cm_10deg")),
        )
        b = metrics["mean_pose_baseline"].get(split)
        if b:
            t.add_row(
                "  mean pose", "", f"{b['position_cm_mean']:.2f}", "", f"{b['orientation_deg_mean']:.2f}", style="dim"
            )
    console.print(t)
    along = {split: m for split, m in metrics["splits"].items() if "depth_cm_mean" in m}
    if along:  # where the camera is known: one view measures depth worst
        t = Table(
            "split",
            "depth cm",
            "signed (+: too far)",
            "across cm",
            title="The position error along the line of sight and across it",
        )
        for split, m in along.items():
            t.add_row(
                split, f"{m['depth_cm_mean']:.2f}", f"{m['depth_cm_signed_mean']:+.2f}", f"{m['lateral_cm_mean']:.2f}"
            )
        console.print(t)


@app.command("evaluate")
def evaluate_cmd(
    run: Path = typer.Argument(..., help="A Regressor run, or a pipeline RUN (its refined poses when it has them)."),
    data: Path | None = typer.Option(None, help="Dataset to evaluate on (default: the one it was trained on)."),
    compare: Path | None = typer.Option(
        None, help="A BOP results CSV (another method's poses) to score on exactly the same frames."
    ),
    held: bool = typer.Option(
        False,
        "--held",
        help="Also the poses of the object held in the gripper: each round's grasp from its frames so far "
        "with the robot's kinematics (frames.csv's gripper poses).",
    ),
) -> None:
    """Per-split pose errors, the mean-pose baseline, predictions.csv, plots; merged into RUN/metrics.json.

    On a `mfpose import bop` dataset also BOP's re / te, ADD(-S) at 10 % of the diameter and 5 cm / 5°,
    for each of mfpose's poses and the --compare file, side by side (RUN/metrics.json "bop"). With --held, the
    refined poses (else the Regressor's) made into held ones (mfpose.tracker.held; RUN/metrics.json "held")."""
    from mfpose.data.dataset import Dataset, DatasetError
    from mfpose.data.importers import ImporterError
    from mfpose.evaluation.evaluate import merge_metrics
    from mfpose.io import read_json_object
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.predict import RegressorError

    pipeline_run = (run / "pipeline.json").is_file()
    try:
        with writing(run):
            metrics = (
                read_json_object(run / "metrics.json", DatasetError) if pipeline_run else evaluate_regressor(run, data)
            )
            data = data or Path(read_json_object(run / "config.json", DatasetError)["data"])
            ds = Dataset.load(data)
            bop = None
            if ds.info.get("source") == "bop" or compare is not None:
                bop = _bop_metrics(ds, run, pipeline_run, compare)
                metrics = merge_metrics(run, {"bop": bop})
            if held:
                metrics = merge_metrics(run, {"held": _held_metrics(ds, run, pipeline_run)})
    except (RegressorError, DatasetError, ImporterError, FileNotFoundError) as e:
        fail(str(e))
    _print_pose_metrics(metrics)
    if held:
        title = f"Held in the gripper ({metrics['held']['poses']} poses, each round's grasp from its frames so far)"
        _print_pose_metrics({**metrics, "splits": metrics["held"]["splits"]}, title)
    if bop:
        _print_bop_metrics(bop)
    console.print(f"metrics: {run / 'metrics.json'}; predictions: {run / 'predictions.csv'}; plots: {run / 'plots'}")


def _held_metrics(ds, run: Path, pipeline_run: bool) -> dict:
    from mfpose.tracker.held import evaluate_held

    refined = run / "refine" / "predictions.csv"
    if pipeline_run and refined.is_file():
        return {"poses": "refined", "splits": evaluate_held(ds, refined, "refined")}
    predictions = run / ("regressor" if pipeline_run else ".") / "predictions.csv"
    return {"poses": "regressor", "splits": evaluate_held(ds, predictions, "pred")}


def _bop_metrics(ds, run: Path, pipeline_run: bool, compare: Path | None) -> dict:
    from mfpose.data.importers.bop_results import compare_bop, read_predictions

    poses, splits = read_predictions(run / ("regressor" if pipeline_run else ".") / "predictions.csv", "pred")
    methods = {"regressor": poses}
    refined = run / "refine" / "predictions.csv"
    if pipeline_run and refined.is_file():  # the refine stage's frames, scored for both
        poses, splits = read_predictions(refined, "refined")
        methods = {"refined": poses, **methods}
    return compare_bop(ds, methods, {s: ids for s, ids in splits.items() if s != "train"}, compare)


def _print_bop_metrics(bop: dict) -> None:
    """One table per split, a column per method, so that an 80-column terminal shows every method's name whole."""
    rows = (
        ("te cm mean", "te_cm_mean"),
        ("te cm median", "te_cm_median"),
        ("re ° mean", "re_deg_mean"),
        ("re ° median", "re_deg_median"),
        ("ADD(-S) 0.1d", "add_10"),
        ("5cm/5°", "acc_5cm_5deg"),
    )
    symmetric = " (ADD-S: a symmetric object)" if bop.get("symmetric") else ""
    for split, e in bop["splits"].items():
        methods = {k: m for k, m in e.items() if isinstance(m, dict) and "te_cm_mean" in m}
        gone = ", ".join(f"{k} {v}" for k, v in e["missing"].items() if v)
        t = Table(
            "",
            *(Column(name, overflow="fold") for name in methods),
            title=f"{split}: BOP metrics on the same {e['n']} frames{symmetric}",
            caption=f"frames missing: {gone}" if gone else None,
        )
        for label, key in rows:
            t.add_row(label, *(_with_interval(m, key) for m in methods.values()))
        console.print(t)
        for name, d in (e.get("paired") or {}).items():
            diffs = ", ".join(
                f"{label} {d[f'{k}_diff']:+.2f}{unit} [{d[f'{k}_diff_ci95'][0]:+.2f}, {d[f'{k}_diff_ci95'][1]:+.2f}]"
                for k, label, unit in (
                    ("te_cm_median", "te median", " cm"),
                    ("re_deg_median", "re median", "°"),
                    ("te_cm_mean", "te mean", " cm"),
                    ("re_deg_mean", "re mean", "°"),
                )
            )
            console.print(f"{split}: {name} less {d['against']} on the same {e['n']} frames: {diffs}", highlight=False)
        for name, worst in (e.get("worst") or {}).items():
            for key, what, unit in (("re_deg", "turns", "°"), ("te_cm", "positions", " cm")):
                frames = ", ".join(
                    f"{w['frame_id']} {w['value']:.1f}{unit} ({w['share']:.0%} of the sum"
                    + (f", {w['visib_fract']:.0%} visible)" if w["visib_fract"] is not None else ")")
                    for w in worst[key]
                )
                console.print(f"{split}: {name}'s worst {what}: {frames}", highlight=False)
    console.print(
        "[...]: 95 % bootstrap intervals over the frames (paired: the same frames drawn for both)", highlight=False
    )


def _with_interval(m: dict, key: str) -> str:
    """``m[key]`` and its bootstrap interval ``m[key + "_ci95"]`` (metrics written before it have none)."""
    ci = m.get(f"{key}_ci95")
    return f"{m[key]:.2f}" + (f"\n[{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")


# ----------------------------------------------------------------------------- label (issue 3)
label_app = typer.Typer(
    help="The Approximate Labeler: GAP-HiRes classifier, CAM + CSM, GrabCut masks.", no_args_is_help=True
)
app.add_typer(label_app, name="label")


@label_app.command("posed")
def label_posed_cmd(
    data: Path = typer.Argument(
        ..., help="A posed dataset without noclass frames (a BOP import, a hand-held sequence)."
    ),
    run: Path = typer.Argument(..., help="Run folder: RUN/masks/<image path>.png, RUN/figures/labeler_posed.png."),
    object_name: str | None = typer.Option(None, "--object", help="The object (default: the dataset's only one)."),
    radius: float | None = typer.Option(
        None, help="The prior: the object lies within this many metres of its origin (default 0.13)."
    ),
    splits: str | None = typer.Option(None, help="Comma-separated splits to carve from and label (default train,val)."),
    source: Literal["auto", "carve"] | None = typer.Option(
        None, help="auto: the dataset's own masks/ when it has them (default); carve: always carve."
    ),
    profile: Profile = typer.Option("cpu", help="Size profile: tiny (tests), cpu (this machine), thesis."),
) -> None:
    """Label a posed sequence by colour-voted carving: masks from the poses and the images alone (no mesh)."""
    from mfpose.config import PosedLabelerConfig
    from mfpose.data.dataset import DatasetError
    from mfpose.io import read_json_object
    from mfpose.model.object_model import ModelError
    from mfpose.model.posed_masks import label_posed

    try:
        cfg = PosedLabelerConfig.for_profile(
            profile,
            object=object_name,
            radius_m=radius,
            splits=tuple(_names(splits)) if splits else None,
            source=source,
        )
        with writing(run):
            doc = label_posed(data, run, cfg, log=_log)
    except (ValueError, ModelError, DatasetError) as e:
        fail(str(e))
    m = read_json_object(run / "metrics.json", ModelError) if (run / "metrics.json").is_file() else {}
    iou = ", ".join(f"{k} {v['iou']:.3f}" for k, v in (m.get("labeler") or {}).get("splits", {}).items())
    console.print(
        f"{doc['method']}: {len(doc['frames'])} masks of {doc['object']} in {run / 'masks'} ({doc['seconds']:.1f} s)"
        + (f"; IoU against gt_masks: {iou}" if iou else ""),
        highlight=False,
    )


@label_app.command("train")
def label_train_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder (the checkpoint goes to RUN/labeler/; resumes when present)."),
    setting: Setting | None = typer.Option(
        None, case_sensitive=False, help="sol: the object vs noclass (default); mol: every object + noclass."
    ),
    object_name: str | None = typer.Option(None, "--object", help="The object of the SOL setting."),
    backbone: Backbone | None = typer.Option(
        None, case_sensitive=False, help="The classifier's backbone (default: the profile's)."
    ),
    backbone_end: str | None = typer.Option(None, help="Layer to cut the backbone at, e.g. stride16, conv5_3_hires."),
    weights: Path | None = typer.Option(None, help="Local backbone weights file (a torchvision state dict)."),
    profile: Profile = typer.Option("cpu", help="Size profile: tiny (tests), cpu (this machine), thesis (the paper)."),
    iterations: int | None = typer.Option(None, help="Training steps (default: the profile's)."),
    lr: float | None = typer.Option(None, help="Initial SGD learning rate (default: the profile's)."),
    image_size: str | None = image_size_option("HEIGHTxWIDTH of the classifier's input (default: the profile's)."),
    seed: int | None = typer.Option(None, help="Seed of sampling and augmentation (default 0)."),
    threads: int | None = threads_option(),
) -> None:
    """Train the Labeler's GAP-HiRes classifier (resumes an interrupted run)."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.data.dataset import DatasetError
    from mfpose.labeler.classifier import LabelerError, train_labeler

    _set_threads(threads)
    try:
        cfg = LabelerConfig.for_profile(
            profile,
            setting=setting,
            object=object_name,
            backbone=backbone,
            backbone_end=backbone_end,
            weights=str(weights) if weights else None,
            iterations=iterations,
            lr=lr,
            seed=seed,
            image_size=image_size,
        )
        with writing(run):
            r = train_labeler(data, run, cfg)
    except (LabelerError, DatasetError, WeightsUnavailable, ValueError) as e:
        fail(str(e))
    acc = ", ".join(f"{k} {v:.3f}" for k, v in r.accuracy.items() if v is not None)
    resumed = f" (resumed at step {r.resumed_from})" if r.resumed_from else ""
    console.print(
        f"trained {'/'.join(r.classes)} for {r.step} steps{resumed} in {r.seconds:.0f} s; backbone weights: "
        f"{r.weights}; accuracy: {acc or '-'}",
        highlight=False,
    )


@label_app.command("run")
def label_run_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder with a trained Labeler; masks go to RUN/masks/."),
    splits: str | None = typer.Option(
        None, callback=_names, help="Comma-separated splits to label (default train,val,test)."
    ),
    cam_class: CamClass | None = typer.Option(
        None, case_sensitive=False, help="CAM/CSM of the 'top' class (thesis) or the frame's known 'label'."
    ),
    cam_versus: CamVersus | None = typer.Option(
        None,
        case_sensitive=False,
        help="CAM/CSM of the class's logit ('none', thesis) or its margin over 'noclass' (default 'auto': MOL).",
    ),
    full_resolution_cams: bool | None = typer.Option(
        None,
        "--full-resolution-cams/--training-size-cams",
        help="Run the classifier on the full image (x --cam-scale).",
    ),
    cam_scale: float | None = typer.Option(None, help="Scale of the image for full-resolution CAMs."),
    cam_threshold: float | None = typer.Option(
        None, help="Share of the CAM's peak that bounds the spotlight (thesis 0.35)."
    ),
    prior_radius_m: float | None = typer.Option(
        None,
        "--prior-radius",
        help="Kinematic prior: foreground seeds within this many metres of the object's projected origin.",
    ),
    kinematic_prior: bool | None = typer.Option(
        None, "--kinematic-prior/--no-kinematic-prior", help="Restrict seeds near the object's projected position."
    ),
    threads: int | None = threads_option(),
) -> None:
    """Write an approximate mask per image (Algorithm 1), resumable."""
    from mfpose.data.dataset import DatasetError
    from mfpose.labeler import label_dataset
    from mfpose.labeler.classifier import LabelerError

    _set_threads(threads)
    overrides = dict(
        cam_class=cam_class,
        cam_versus=cam_versus,
        full_resolution_cams=full_resolution_cams,
        cam_scale=cam_scale,
        cam_threshold=cam_threshold,
        kinematic_prior=kinematic_prior,
        prior_radius_m=prior_radius_m,
    )
    try:
        with writing(run):
            s = label_dataset(run, data, splits, overrides)
    except (LabelerError, DatasetError, ValueError) as e:
        fail(str(e))
    console.print(
        f"labelled {s['frames']} images of {', '.join(s['splits'])} into {run / 'masks'}: "
        f"{s['fallback_to_foreground']} fell back to the foreground model, {s['empty_masks']} empty",
        highlight=False,
    )


@label_app.command("figure")
def label_figure_cmd(
    run: Path = typer.Argument(..., help="Run folder with a trained Labeler."),
    frame_id: str = typer.Argument(..., help="frame_id of the image (see frames.csv)."),
    out: Path = typer.Option(..., "--out", help="Figure to write (PNG, PDF, JPEG)."),
    data: Path | None = typer.Option(None, help="Dataset folder (default: the one the Labeler was trained on)."),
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
        with writing(run):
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


# ----------------------------------------------------------------------------- segment (issue 4)
segment_app = typer.Typer(
    help="The Segmenter: learns from the Labeler's masks, segments any image fast.", no_args_is_help=True
)
app.add_typer(segment_app, name="segment")


@segment_app.command("train")
def segment_train_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(
        ..., help="Run folder with the Labeler's masks (RUN/masks/); the Segmenter goes to RUN/segmenter/."
    ),
    model: SegmenterModel | None = typer.Option(
        None,
        case_sensitive=False,
        help="fast (EfficientNet-Lite0 + LR-ASPP) or faithful (DeepLabV3-ResNet101); default: the profile's.",
    ),
    setting: Setting | None = typer.Option(
        None,
        case_sensitive=False,
        help="sol (the object vs background) or mol (every object); default: the run's Labeler's.",
    ),
    object_name: str | None = typer.Option(
        None, "--object", help="The object of the SOL setting (default: the run's Labeler's)."
    ),
    profile: Profile = typer.Option("cpu", help="Size profile: tiny (tests), cpu (this machine), thesis (the paper)."),
    weights: Path | None = typer.Option(
        None,
        help="Local weights: faithful, a torchvision deeplabv3_resnet101 state dict (COCO_WITH_VOC_LABELS_V1); "
        "fast, an efficientnet-lite0 one.",
    ),
    pretrained: bool | None = typer.Option(
        None,
        "--pretrained/--no-pretrained",
        help="Start from pretrained weights (default), or random ones (for timing).",
    ),
    iterations: int | None = typer.Option(None, help="Training steps (default: the profile's)."),
    image_size: str | None = image_size_option("HEIGHTxWIDTH the network runs at (default: the profile's)."),
    seed: int | None = typer.Option(None, help="Seed of initialisation, sampling and augmentation."),
    camera_effects: float | None = typer.Option(
        None, help="Real photographs: blur, noise, JPEG and lighting, each with this probability (default 0)."
    ),
    occluders: int | None = typer.Option(
        None, help="Real clutter: up to this many patches of other frames over the object, labelled background."
    ),
    paste_objects: float | None = typer.Option(
        None, help="Copy-paste: with this probability a frame gets another's object at a random place (default 0)."
    ),
    class_weights: Literal["none", "balanced"] | None = typer.Option(
        None, help="balanced: weight the loss by 1/sqrt(class share), for small objects (default none)."
    ),
    threads: int | None = threads_option(),
) -> None:
    """Train the Segmenter on the Labeler's masks (resumes an interrupted run)."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.data.dataset import DatasetError
    from mfpose.segmenter import SegmenterError, train_segmenter

    _set_threads(threads)
    try:
        cfg = SegmenterConfig.for_profile(
            profile,
            model=model,
            setting=setting,
            object=object_name,
            weights=str(weights) if weights else None,
            pretrained=pretrained,
            iterations=iterations,
            seed=seed,
            image_size=image_size,
            camera_effects=camera_effects,
            occluders=occluders,
            paste_objects=paste_objects,
            class_weights=class_weights,
        )
        with writing(run):
            r = train_segmenter(data, run, cfg)
    except (SegmenterError, DatasetError, WeightsUnavailable, ValueError) as e:
        fail(str(e))
    fr = r.frames
    resumed = f" (resumed at step {r.resumed_from})" if r.resumed_from else ""
    loss = f"; final loss {r.history[-1]['loss']:.4f}" if r.history else ""
    console.print(
        f"trained the Segmenter ({'/'.join(r.classes)}) for {r.step} steps{resumed} in {r.seconds:.0f} s on "
        f"{fr.get('images', 0)} images ({fr.get('noclass', 0)} noclass; {len(fr.get('empty_masks_left_out', []))} "
        f"with an empty Labeler mask left out){loss}; weights: {r.weights}",
        highlight=False,
    )


@segment_app.command("run")
def segment_run_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="Run folder with a trained Segmenter; images go to RUN/segmented/."),
    splits: str | None = typer.Option(None, callback=_names, help="Comma-separated splits to segment (default: all)."),
    threads: int | None = threads_option(),
) -> None:
    """Write every image of the Segmenter's objects (and noclass) with its background black to
    RUN/segmented/<image path>; resumable. An unreadable image or one of the wrong size is skipped and
    named; all others are written, then the command exits 1 (fix them and run again: only they are redone)."""
    from mfpose.data.dataset import DatasetError
    from mfpose.segmenter import SegmenterError, segment_dataset

    _set_threads(threads)
    try:
        with writing(run):
            s = segment_dataset(run, data, splits)
    except (SegmenterError, DatasetError, ValueError) as e:
        fail(str(e))
    console.print(
        f"segmented {s['written']} images of {', '.join(s['splits'])} into {s['output']} ({s['kept']} already there)",
        highlight=False,
    )
    if s["skipped"]:
        for frame_id, problem in s["skipped"].items():
            err.print(f"- skipped {frame_id}: {problem}", highlight=False)
        fail(
            f"{len(s['skipped'])} image{'s' if len(s['skipped']) > 1 else ''} could not be segmented and "
            f"{'were' if len(s['skipped']) > 1 else 'was'} skipped (listed above); fix and run again"
        )


@segment_app.command("evaluate")
def segment_evaluate_cmd(
    data: Path = typer.Argument(..., help="Dataset folder with gt_masks/ (simulated data)."),
    run: Path = typer.Argument(..., help="Run folder with a trained Segmenter."),
    overlays: int = typer.Option(
        0, min=0, help="Write this many overlay pictures of test and test2 frames each to RUN/segmenter/overlays/."
    ),
    threads: int | None = threads_option(),
) -> None:
    """IoU per split against gt_masks/ beside the Labeler's on the same frames, and the latency;
    merges segmenter_iou into RUN/metrics.json."""
    from mfpose.data.dataset import DatasetError
    from mfpose.segmenter import SegmenterError, evaluate_segmenter

    _set_threads(threads)
    try:
        with writing(run):
            m = evaluate_segmenter(data, run, overlays=overlays)
    except (SegmenterError, DatasetError, ValueError) as e:
        fail(str(e))
    d = m["segmenter"]
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    t = Table(
        "split",
        "object",
        "n",
        "Segmenter IoU",
        "Labeler IoU (same frames)",
        "Segmenter IoU (same frames)",
        title=f"Segmenter ({d['model']}; {d['weights']})",
    )
    for split, s in d["splits"].items():
        if len(s["objects"]) > 1:  # MOL: each object, then all of them
            for obj, o in s["objects"].items():
                t.add_row(split, obj, str(o["n"]), f(o["iou"]), "", "")
        vs = s.get("vs_labeler", {})
        t.add_row(
            split,
            "/".join(s["objects"]) if len(s["objects"]) == 1 else "all",
            str(s["n"]),
            f(s["iou"]),
            f(vs.get("labeler_iou")),
            f(vs.get("segmenter_iou")),
        )
    console.print(t)
    size = "x".join(map(str, d["latency_size"]))
    console.print(
        f"latency {d['latency_ms']:.1f} ms per {size} frame (batch 1, {d['latency_threads']} threads); "
        f"{len(d['overlays'])} overlays -> {run / 'segmenter' / 'overlays'}; metrics -> {run / 'metrics.json'}",
        highlight=False,
    )


# ----------------------------------------------------------------------------- pipeline, experiments, report (issue 6)
pipeline_app = typer.Typer(
    help="The whole pipeline for one experiment: label, segment, regress, evaluate.", no_args_is_help=True
)
experiments_app = typer.Typer(help="Grids of pipeline runs (the thesis' 28 experiments).", no_args_is_help=True)
app.add_typer(pipeline_app, name="pipeline")
app.add_typer(experiments_app, name="experiments")


@pipeline_app.command("run")
def pipeline_run_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(
        ..., help="Run folder (created; finished stages are skipped, interrupted ones resumed)."
    ),
    profile: PipelineProfile | None = typer.Option(None, case_sensitive=False, help="Size profile (default cpu)."),
    object_name: str | None = typer.Option(None, "--object", help="The Regressor's object, or 'all' (MOL)."),
    setting: Setting | None = typer.Option(
        None,
        case_sensitive=False,
        help="sol (one object vs noclass) or mol (every object): the Labeler and Segmenter's classes.",
    ),
    segmented: bool | None = typer.Option(
        None, "--segmented/--baseline", help="Regress on segmented images (default) or raw ones."
    ),
    loss: Loss | None = typer.Option(None, case_sensitive=False, help="The Regressor's loss (default mse+quatdif)."),
    paste_backgrounds: Path | None = typer.Option(
        None, help="Segment-and-paste: train on segmented objects pasted on these photos, run on raw images."
    ),
    config: Path | None = typer.Option(
        None, help="TOML / YAML / JSON file of settings (a RUN/config.json too); flags override it."
    ),
    shared: Path | None = typer.Option(
        None, help="Folder of the shareable Labeler / Segmenter stages (default RUN/shared)."
    ),
    seed: int | None = typer.Option(None, help="Seed of every stage (default 0)."),
    refine: bool | None = typer.Option(
        None,
        "--refine/--no-refine",
        help="Also build the object model and refine the Regressor's poses with it (metrics: splits refined, "
        "regressor_splits the Regressor's own).",
    ),
    rendered_views: int | None = typer.Option(
        None, min=0, help="Also train the Regressor on this many renders of the object model (RUN/views; default 0)."
    ),
    rendered_views_deg: float | None = typer.Option(
        None, help="Turn each rendered view up to this many degrees from a training orientation (default 30)."
    ),
) -> None:
    """Train the Labeler, Segmenter and Regressor as needed and evaluate (SPEC §12)."""
    from mfpose.pipeline import load_pipeline_config, run_pipeline, stage_errors

    if paste_backgrounds and segmented is False:
        fail("--paste-backgrounds trains on segmented objects (the Labeler and Segmenter run); not with --baseline")
    inp = "pasted" if paste_backgrounds else None if segmented is None else "segmented" if segmented else "baseline"
    try:
        cfg = load_pipeline_config(
            config,
            profile=profile,
            object=object_name,
            setting=setting,
            input=inp,
            loss=loss,
            paste_backgrounds=str(paste_backgrounds) if paste_backgrounds else None,
            seed=seed,
            refine=refine,
            rendered_views=rendered_views,
            rendered_views_deg=rendered_views_deg,
        )
        result = run_pipeline(data, run, cfg, shared=shared, log=_log)
    except stage_errors() as e:
        fail(str(e))
    _print_pose_metrics(result.metrics)
    m = result.metrics
    iou = [f"{k} {m[k]:.3f}" for k in ("labeler_iou", "cam_iou") if isinstance(m.get(k), float)]
    iou += [f"segmenter_iou {k} {v:.3f}" for k, v in (m.get("segmenter_iou") or {}).items() if isinstance(v, float)]
    if iou:
        console.print(", ".join(iou), highlight=False)
    console.print(
        f"ran: {', '.join(result.ran()) or 'nothing (every stage was up to date)'}; metrics: {run / 'metrics.json'}; "
        f"config: {run / 'config.json'}; report: mfpose report {run}",
        highlight=False,
    )


@experiments_app.command("thesis28")
def experiments_thesis28_cmd(
    data: Path = typer.Argument(..., help="Dataset folder (with mug, pitcher and remote)."),
    out: Path = typer.Argument(..., help="Folder of the grid: runs/, shared/, experiments.json (resumable)."),
    profile: PipelineProfile | None = typer.Option(None, case_sensitive=False, help="Size profile (default cpu)."),
    shard: str | None = typer.Option(
        None, help="Run only shard i of n (1-based, e.g. 2/4; a SLURM array: $SLURM_ARRAY_TASK_ID/N)."
    ),
    objects: str = typer.Option("mug,pitcher,remote", callback=_names, help="Comma-separated objects of the grid."),
    paste_backgrounds: Path | None = typer.Option(
        None, help="Also run every Segmented experiment as Pasted (segment-and-paste on these photos)."
    ),
    config: Path | None = typer.Option(
        None, help="TOML / YAML / JSON file of stage settings applied to every experiment."
    ),
    seed: int | None = typer.Option(None, help="Seed of every stage (default 0)."),
    refine: bool | None = typer.Option(
        None,
        "--refine/--no-refine",
        help="Also refine every Segmented (and Pasted) one-object experiment with its object model: "
        "the tables gain a 'Segmented + refined' input.",
    ),
) -> None:
    """The thesis' 28 experiments: {Baseline, Segmented} x {MSE+MSE, MSE+QuatDif} x {MOL: 3 objects + all;
    SOL: 3 objects}."""
    from mfpose.experiments import parse_shard, run_experiments, thesis_grid
    from mfpose.pipeline import load_pipeline_config, stage_errors

    try:
        base = load_pipeline_config(
            config,
            profile=profile,
            seed=seed,
            input="pasted" if paste_backgrounds else None,
            paste_backgrounds=str(paste_backgrounds) if paste_backgrounds else None,
            refine=refine,
        )
        inputs = ("baseline", "segmented", "pasted") if paste_backgrounds else ("baseline", "segmented")
        grid = thesis_grid(objects, inputs)
        summary = run_experiments(data, out, grid, base, parse_shard(shard), grid="thesis28", log=_log)
    except stage_errors() as e:
        fail(str(e))
    console.print(
        f"{summary['done']} of {summary['total']} experiments finished; summary: {out / 'experiments.json'}; "
        f"tables: mfpose report {out}",
        highlight=False,
    )


@app.command("report")
def report_cmd(target: Path = typer.Argument(..., help="A pipeline RUN folder, or a grid's OUT folder.")) -> None:
    """Write report.md and a self-contained report.html: result tables, plots, Labeler and Segmenter figures."""
    from mfpose.evaluation.report import ReportError, write_report

    try:
        r = write_report(target)
    except ReportError as e:
        fail(str(e))
    console.print(f"wrote {r['html']} and {r['markdown']} ({len(r['tables'])} tables)", highlight=False)


# ----------------------------------------------------------------------------- model (issue 13)
model_app = typer.Typer(
    help="The self-built object model: a voted visual hull from posed frames and masks.", no_args_is_help=True
)
app.add_typer(model_app, name="model")


@model_app.command("views")
def model_views_cmd(
    data: Path = typer.Argument(..., help="The dataset the model was built from."),
    model: Path = typer.Argument(..., help="The model's folder (RUN/model, `mfpose model build`)."),
    out: Path = typer.Argument(..., help="A new folder for the views (a dataset of their own)."),
    count: int = typer.Option(600, min=1, help="Views to render."),
    max_deg: float = typer.Option(
        30.0, min=0.0, max=180.0, help="Each view turns a training frame's orientation by up to this many degrees."
    ),
    backgrounds: Path | None = typer.Option(
        None, help="Photos to show the views on (for a Regressor on raw images; default black, as segmented)."
    ),
    seed: int = typer.Option(0, help="Seed of the frames, turns and photo crops."),
) -> None:
    """Render the object model at orientations around and beyond the training frames' (issue 14), for
    `mfpose regress train --rendered-views OUT`; OUT/contact_sheet.png shows them."""
    from mfpose.data.contact_sheet import write_contact_sheet
    from mfpose.data.dataset import Dataset, DatasetError
    from mfpose.io import LOCK_NAME
    from mfpose.model import ModelError, ObjectModel
    from mfpose.model.views import write_rendered_views
    from mfpose.regressor.predict import RegressorError
    from mfpose.regressor.train import load_backgrounds
    from mfpose.training import StageProgress

    if out.exists() and any(p.name != LOCK_NAME for p in out.iterdir()):
        fail(f"{out} is not empty; the views go to a new folder")
    try:
        ds = Dataset.load(data)
        m = ObjectModel.load(model)
        obj = m.card.get("object")
        if obj not in ds.classes:
            fail(f"{model / 'model.json'}: its object {obj!r} is not in {data}")
        photos = load_backgrounds(backgrounds, ds.image_size) if backgrounds else None
        with writing(out), StageProgress(True) as prog:
            prog.stage("rendering views", count)
            views = write_rendered_views(ds, m, obj, out, count, max_deg, seed, photos, prog.advance)
            sheet = write_contact_sheet(views, out / "contact_sheet.png")
    except (ModelError, DatasetError, RegressorError, ValueError) as e:
        fail(str(e))
    console.print(f"{count} views of the {obj} turned up to {max_deg:g}° -> {out} (sheet: {sheet})", highlight=False)


@model_app.command("build")
def model_build_cmd(
    data: Path = typer.Argument(..., help="Dataset folder."),
    run: Path = typer.Argument(..., help="A Labeler run (RUN/masks/) or a pipeline run; the model goes to RUN/model/."),
    out: Path | None = typer.Option(None, help="Folder of the model (default RUN/model)."),
    masks: Path | None = typer.Option(
        None, help="A folder of <image path>.png masks instead of the run's (a real dataset's own)."
    ),
    mask_source: MaskSource | None = typer.Option(
        None,
        help="Whose masks carve: segmenter (the run's Segmenter's predictions), labeler (RUN/masks), or auto "
        "(the Segmenter's when the run has one, unless the posed Labeler made the masks; default).",
    ),
    object_name: str | None = typer.Option(
        None, "--object", help="The object (default: the run's Labeler's, or the dataset's only one)."
    ),
    profile: Profile = typer.Option("cpu", help="Size profile."),
    voxel_mm: float | None = typer.Option(None, help="Side of the voxels (mm, default 2)."),
    vote: float | None = typer.Option(
        None, help="Share of the views seeing a voxel that must have it in their mask (default 0.95)."
    ),
    direction_kernel_deg: float | None = typer.Option(
        None,
        help="Each view votes by 1 / (the views within about this angle of its direction), so that the few views "
        "across the common line of sight are not outvoted (0: all alike; default 15).",
    ),
    grasp_vote: float | None = typer.Option(
        None,
        help="A voxel that this share of one grasp's views has in their mask stays where all views give it "
        "--grasp-floor and it lies beyond --hand-radius-m of that grasp's gripper: the hand hides part of the "
        "object in every view of a grasp (0: off; default 0.99).",
    ),
    grasp_floor: float | None = typer.Option(None, help="See --grasp-vote (default 0.8)."),
    hand_radius_m: float | None = typer.Option(None, help="See --grasp-vote (m, default 0.02)."),
    min_views: int | None = typer.Option(None, help="Views that must see a voxel (default 10)."),
    max_views: int | None = typer.Option(
        None, help="Frames used at the most, spread over the training rounds (default 400)."
    ),
    snap_iterations: int | None = typer.Option(
        None,
        help="Snap the masks onto the images' edges by this many GrabCut iterations before they carve; the "
        "tracker then snaps its masks the same way before refinement (0: as they are; default 1, tiny 0).",
    ),
    snap_band_px: int | None = typer.Option(
        None, help="See --snap-iterations: the mask eroded by this is surely the object (px, default 2)."
    ),
) -> None:
    """Carve the object from its training frames' poses and masks, colour it, write PLY files and a card;
    in simulation, its distance to the simulator's object goes to RUN/metrics.json under 'model'."""
    from mfpose.config import ModelConfig
    from mfpose.data.dataset import DatasetError
    from mfpose.model import ModelError
    from mfpose.model.build import build_object_model
    from mfpose.refine.calibrate import silhouette_scale

    try:
        cfg = ModelConfig.for_profile(
            profile,
            object=object_name,
            voxel_mm=voxel_mm,
            vote=vote,
            direction_kernel_deg=direction_kernel_deg,
            grasp_vote=grasp_vote,
            grasp_floor=grasp_floor,
            hand_radius_m=hand_radius_m,
            min_views=min_views,
            max_views=max_views,
            mask_source=mask_source,
            snap_iterations=snap_iterations,
            snap_band_px=snap_band_px,
        )
        with writing(run):
            card = build_object_model(data, run, cfg, out=out, masks=masks, log=_log, calibrate=silhouette_scale)
    except (ModelError, DatasetError, ValueError) as e:
        fail(str(e))
    e = card.get("evaluation")
    extent = " x ".join(f"{v * 100:.1f}" for v in card["extent_m"])
    console.print(
        f"model of {card['object']}: {extent} cm, diameter {card['diameter_m'] * 100:.1f} cm, "
        f"{card['vertices']} vertices from {card['views']} views in {card['seconds']:.0f} s -> {out or run / 'model'}",
        highlight=False,
    )
    if e:
        truth = "the simulator's object" if e["reference"] == "sim" else "the dataset's CAD model"
        console.print(
            f"vs {truth}: model -> mesh {e['model_to_mesh_mm']:.2f} mm, mesh -> model "
            f"{e['mesh_to_model_mm']:.2f} mm, chamfer {e['chamfer_mm']:.2f} mm, voxel IoU {e['voxel_iou']:.3f}",
            highlight=False,
        )


# ----------------------------------------------------------------------------- the object library (issue 19)
library_app = typer.Typer(
    help="An object library: one shared frozen base, per-object heads added one at a time.", no_args_is_help=True
)
app.add_typer(library_app, name="library")


@library_app.command("add")
def library_add_cmd(
    library: Path = typer.Argument(..., help="Library folder (created by the first add)."),
    run: Path = typer.Argument(..., help="A SOL run: its Regressor, Segmenter (and object model)."),
    name: str | None = typer.Option(None, help="The object's name in the library (default: the run's object)."),
    data: Path | None = typer.Option(None, help="Dataset for its presence head (default: the Regressor's own)."),
    profile: Profile = typer.Option("cpu", help="Size profile."),
    presence_threshold: float | None = typer.Option(
        None, min=0, max=1, help="Presence probability from which the object is looked for (default 0.5)."
    ),
    paste_backgrounds: Path | None = typer.Option(
        None, help="Photos to paste the object (cut out by the run's Labeler masks) on, for its presence unit."
    ),
    paste_copies: int | None = typer.Option(None, min=1, help="Pasted copies of each object frame (default 2)."),
    threads: int = threads_option(2),
) -> None:
    """Add one object; the others' files are not touched. Trains its presence unit on the shared base."""
    from mfpose.config import LibraryConfig
    from mfpose.library import Library, LibraryError

    _set_threads(threads)
    try:
        cfg = LibraryConfig.for_profile(
            profile,
            presence_threshold=presence_threshold,
            paste_backgrounds=str(paste_backgrounds) if paste_backgrounds else None,
            paste_copies=paste_copies,
        )
        lib = Library.open(library, create=True)
        lib.add(run, name=name, data=data, cfg=cfg, log=_log)
    except (LibraryError, ValueError) as e:
        fail(str(e))
    _print_library(Library.open(library))


@library_app.command("remove")
def library_remove_cmd(
    library: Path = typer.Argument(..., help="Library folder."),
    name: str = typer.Argument(..., help="The object to remove."),
) -> None:
    """Remove one object; the others stay as they are."""
    from mfpose.library import Library, LibraryError

    try:
        Library.open(library).remove(name)
    except LibraryError as e:
        fail(str(e))
    _log(f"removed {name} from {library}")
    _print_library(Library.open(library))


@library_app.command("list")
def library_list_cmd(library: Path = typer.Argument(..., help="Library folder.")) -> None:
    """The library's base and objects, with when each was learnt and its metrics."""
    from mfpose.library import Library, LibraryError

    try:
        _print_library(Library.open(library))
    except LibraryError as e:
        fail(str(e))


def _print_library(lib) -> None:
    console.print(f"{lib.root}: base {lib.base.describe() if lib.base else '(none yet)'}", highlight=False)
    t = Table(
        "object", "added", "input", "model", "presence on test: recall / false pos.", "test cm / deg", "test2 cm / deg"
    )
    for name in lib.names:
        c = lib.card(name)
        splits, fit = c["metrics"]["splits"], c["presence"]

        def err_of(split, splits=splits):
            m = splits.get(split)
            return f"{m['position_cm_mean']:.2f} / {m['orientation_deg_mean']:.2f}" if m else "-"

        t.add_row(
            name,
            c["added"],
            c["regressor"]["input"],
            "yes" if c["model"] else "no",
            f"{(fit.get('test') or fit)['recall']:.3f} / {(fit.get('test') or fit)['false_positive_rate']:.3f}",
            err_of("test"),
            err_of("test2"),
        )
    console.print(t)


@library_app.command("evaluate")
def library_evaluate_cmd(
    library: Path = typer.Argument(..., help="Library folder."),
    data: Path = typer.Argument(..., help="Dataset (a multi-object one: mfpose collect sim --extra-objects N)."),
    out: Path = typer.Option(..., "--out", help="Folder for library_eval.json, detections.csv and overlays."),
    splits: str = typer.Option("test,test2,test2_bg", help="Comma-separated splits."),
    visible: float = typer.Option(0.01, min=0, max=1, help="An object counts as shown from this share of the image."),
    max_frames: int | None = typer.Option(None, min=1, help="At most this many frames per split, spread evenly."),
    reference: Path | None = typer.Option(
        None, help="The same collection without the extras (same seed and settings): the held object alone there too."
    ),
    threads: int = threads_option(2),
) -> None:
    """Found / false-detection rates per object and split, and the library's pose errors next to each
    object's single-object tracker's on the same frames (and, with --reference, on them without the extras)."""
    from mfpose.data.dataset import DatasetError
    from mfpose.tracker import TrackerError
    from mfpose.tracker.library_evaluate import ROLES, evaluate_library

    _set_threads(threads)
    try:
        with writing(out):
            r = evaluate_library(
                library, data, out, tuple(s for s in splits.split(",") if s), visible, max_frames, reference=reference
            )
    except (TrackerError, DatasetError, ValueError) as e:
        fail(str(e))
    for split, entry in r["splits"].items():
        t = Table(
            "object",
            "shown",
            "found",
            "false",
            "mask IoU",
            *(f"{role}: library / alone cm, deg" for role in ROLES),
            *(["held: library / alone without extras"] if reference else []),
            title=split,
        )
        for name, e in entry["objects"].items():

            def pose(role, e=e, key=None):
                m = e.get(role, {}) if key is None else e.get(role, {}).get(key)
                if not m or "n" not in m:
                    return "-"
                return (
                    f"{m['library_cm_mean']:.2f} / {m['single_cm_mean']:.2f}, "
                    f"{m['library_deg_mean']:.1f} / {m['single_deg_mean']:.1f} (n {m['n']})"
                )

            t.add_row(
                name,
                str(e["visible_frames"]),
                _pct(e["found"]),
                _pct(e["false"]),
                _num(e["iou"]),
                *(pose(role) for role in ROLES),
                *([pose("held", key="plain")] if reference else []),
            )
        console.print(t)
        console.print(
            f"{split}: {entry['objects_run_per_frame']:.2f} objects looked for per frame (presence passed), "
            f"{entry['ms_per_frame']:.0f} ms per frame",
            highlight=False,
        )
        empty = entry["empty_frames"]
        if empty["n"]:
            console.print(
                f"{split}: {empty['n']} frames with no object: anything found in {_pct(empty['any_found'])}",
                highlight=False,
            )
    console.print(f"written: {out / 'library_eval.json'}, {out / 'detections.csv'}", highlight=False)


def _pct(v) -> str:
    return "-" if v is None else f"{v:.1%}"


def _num(v) -> str:
    return "-" if v is None else f"{v:.3f}"


# ----------------------------------------------------------------------------- track, export, bench (issue 7)
def _load_tracker(
    run: Path,
    filter_name: str,
    segment: bool | None,
    lost_threshold: float,
    data: Path | None,
    gate: tuple[float, float] | None = None,
    on_size_mismatch: str = "resize",
    refine: bool = False,
    retrieval: str = "lost",
):
    from mfpose.tracker import Tracker, make_filter

    return Tracker.load(
        run,
        filter=make_filter(filter_name, gate=gate),
        segment=segment,
        lost_threshold=lost_threshold,
        data=data,
        on_size_mismatch=on_size_mismatch,
        refine=refine,
        retrieval=retrieval,
    )


@app.command("track")
def track_cmd(
    run: Path = typer.Argument(
        ..., help="Run folder (Regressor at RUN/ or RUN/regressor/; RUN/segmenter/, RUN/labeler/ when present)."
    ),
    source: str | None = typer.Argument(
        None,
        help="Folder of images, video file, camera (opencv:INDEX, INDEX, realsense[:SERIAL]), dataset folder "
        "(or DATA:SPLIT), or a split with --data.",
    ),
    source_option: str | None = typer.Option(None, "--source", help="SOURCE, given as an option instead."),
    out: Path = typer.Option(..., "--out", help="Per-frame CSV to write; the summary goes beside it (.summary.json)."),
    overlay: Path | None = typer.Option(None, help="Overlays: a folder of images, or a video file (.mp4)."),
    filter_name: Literal["none", "slerp", "cv"] = typer.Option(
        "none", "--filter", help="Temporal filter: none, slerp or cv (constant velocity)."
    ),
    gate: str | None = typer.Option(
        None, callback=_gate, help="CM,DEG: a measurement this far from the filter's prediction restarts it."
    ),
    data: Path | None = typer.Option(None, help="Dataset for the camera model (and SOURCE may be one of its splits)."),
    split: str | None = typer.Option(None, help="With a dataset SOURCE: its split (default test2)."),
    objects: str | None = typer.Option(
        None,
        callback=_names,
        help="With a dataset SOURCE: objects whose frames to track (default: the tracked one + noclass).",
    ),
    segment: bool | None = typer.Option(
        None, "--segment/--no-segment", help="Run the Segmenter (default: when the Regressor needs it)."
    ),
    runtime: Literal["torch", "onnx", "torchscript"] = typer.Option(
        "torch", help="torch, or onnx / torchscript (exported now, beside --out)."
    ),
    image_size: str | None = image_size_option("HxW of the frames, for an exported runtime (default: the dataset's)."),
    lost_threshold: float = typer.Option(0.5, min=0, max=1, help="Frames with a lower confidence are flagged lost."),
    max_frames: int | None = typer.Option(
        None, min=1, help="Stop after this many frames (a camera runs until Ctrl-C)."
    ),
    on_size_mismatch: Literal["resize", "refuse"] = typer.Option(
        "resize",
        help="Frames of another size than the run's "
        "training images: resize them as training did (said once) or refuse.",
    ),
    refine: bool = typer.Option(
        False, "--refine", help="Refine each pose with the run's object model (model/; mfpose model build)."
    ),
    retrieval: Literal["lost", "always"] = typer.Option(
        "lost", help="With --refine: also start from retrieved training views after a lost frame, or always."
    ),
    ros_bag: Path | None = typer.Option(
        None, help="Write the track as a ROS 2 bag in this new folder (pose, tf, confidence, lost, overlay)."
    ),
    rosbridge: str | None = typer.Option(None, help="HOST:PORT of a rosbridge server to publish the same topics to."),
    ros_version: int = typer.Option(2, help="With --rosbridge: the ROS behind it, 1 or 2 (their time stamps differ)."),
    rerun: bool = typer.Option(False, "--rerun", help="Spawn the Rerun viewer and log image, mask, pose, latency."),
    rerun_save: Path | None = typer.Option(None, help="Record the Rerun log to this .rrd file."),
    camera_frame: str = typer.Option("camera", help="ROS frame id of the camera's optical frame."),
    robot_frame: str = typer.Option("base", help="ROS frame id of the robot's base (parent of the camera)."),
    held: bool = typer.Option(
        False,
        "--held",
        help="The object is held in the gripper: each pose from the grasp its round's frames so far give, with "
        "the robot's kinematics (a dataset split's gripper poses, or --robot's); replaces --filter.",
    ),
    robot: str | None = typer.Option(
        None,
        help="A live camera's frames come with this robot's gripper pose (package.module:Name, as collect robot's; "
        "SOURCE robot: its own camera), for --held and, with --refine, the hand left out.",
    ),
    robot_option: list[str] | None = ROBOT_OPTIONS_OPTION,
    threads: int = threads_option(2),
) -> None:
    """Track the object through a stream: a pose, confidence, lost flag and stage latencies per frame."""
    from mfpose.data.dataset import NOCLASS, SPLITS
    from mfpose.tracker import LibraryTracker, TrackerError
    from mfpose.tracker.outputs import Frames, LibraryPublished, OutputError, Published, RerunOutput
    from mfpose.tracker.sources import SourceError, open_source
    from mfpose.tracker.track import camera_for, summary_path, track

    _set_threads(threads)
    if (source is None) == (source_option is None):
        fail("give the SOURCE to track once: as the argument after RUN, or as --source")
    source = source or source_option
    if data is not None and source in SPLITS:
        source = f"{data}:{source}"
    try:
        tracker = _load_tracker(
            run, filter_name, segment, lost_threshold, data, gate, on_size_mismatch, refine, retrieval
        )
        if held and (isinstance(tracker, LibraryTracker) or filter_name != "none"):
            fail("--held tracks one object in the gripper, and its poses replace a filter's: no library, no --filter")
        if isinstance(tracker, LibraryTracker):
            if runtime != "torch" or rerun or rerun_save is not None:
                fail(
                    "a library tracks with the torch runtime into its CSV, overlays and ROS outputs; "
                    "Rerun and exports are per run"
                )
            src = open_source(source, split, objects)
            camera = camera_for(tracker.trackers[tracker.object_names[0]], src)
            names = {name: t.object_name for name, t in tracker.trackers.items()}
            frames = Frames(camera_frame, robot_frame)
            outputs = _track_outputs(lambda: LibraryPublished(frames, camera, names), ros_bag, rosbridge, ros_version)
            _track_library(tracker, src, out, overlay, camera, max_frames, outputs)
            return
        chosen = objects or ([tracker.object_name, NOCLASS] if tracker.object_name else None)
        src = open_source(source, split, chosen, _live_robot(robot, robot_option) if robot else None)
        if runtime != "torch":
            from mfpose.tracker.export import exported_tracker

            known = src.dataset or tracker.camera
            size = image_size or (known.image_size if known is not None else None)
            if size is None:
                fail("an exported runtime is traced at one image size: give --image-size HxW")
            tracker = exported_tracker(tracker, out.parent / f"{out.stem}_{runtime}", size, runtime)
        camera, name = camera_for(tracker, src), tracker.object_name
        holding = None
        if held:
            from mfpose.tracker.held import HeldObject, check_kinematics

            origin = None if camera is None else camera.origins.get(name)
            if origin is None or (src.dataset is None and getattr(src, "robot", None) is None):
                fail(
                    f"--held needs the gripper's pose with every frame (a dataset split as SOURCE, or a camera with "
                    f"--robot) and the origin pose of {name!r} in the run's dataset.json"
                )
            if src.dataset is not None:
                check_kinematics(src.dataset)
            holding = HeldObject(origin, camera=camera.camera_to_robot)
        frames = Frames(camera=camera_frame, robot=robot_frame, object=name or "object")
        outputs = _track_outputs(
            lambda: Published(frames, camera, name),
            ros_bag,
            rosbridge,
            ros_version,
            (lambda: RerunOutput(camera, name, spawn=rerun, save=rerun_save)) if rerun or rerun_save else None,
        )
        s = track(
            tracker,
            src,
            out,
            overlay,
            max_frames=max_frames,
            report=lambda m: err.print(f"warning: {m}", highlight=False),
            outputs=outputs,
            held=holding,
        )
    except (TrackerError, SourceError, OutputError, ValueError, OSError) as e:  # DatasetError is a ValueError
        fail(str(e))
    _print_track_summary(s)
    console.print(
        f"poses: {out}; summary: {summary_path(out)}" + (f"; overlay: {overlay}" if overlay else ""), highlight=False
    )
    _print_outputs(s)
    if "camera" in s:
        c = s["camera"]
        console.print(
            f"camera {c['source']}: {c['dropped']} frames dropped, {c['reconnects']} reconnects"
            + (f"; ended: {c['ended']}" if c["ended"] else ""),
            highlight=False,
        )


def _live_robot(spec: str, options: list[str] | None):
    """The robot named ``spec`` (``package.module:Name``, built as ``collect robot`` builds it) whose gripper pose
    goes with each live frame; its connection failing is one sentence."""
    from mfpose.robot import RobotError, load_driver, parse_options
    from mfpose.robot.interface import build

    try:
        return build(
            load_driver(spec, "--robot"), CollectConfig(), parse_options(options, "--robot-option"), spec, "--robot"
        )
    except RobotError as e:
        fail(str(e))


def _track_library(tracker, src, out, overlay, camera, max_frames, outputs) -> None:
    """``mfpose track LIB SOURCE``: every object of the library, frame by frame."""
    from mfpose.tracker.library import track_library
    from mfpose.tracker.track import summary_path

    s = track_library(
        tracker,
        src,
        out,
        overlay,
        camera=camera,
        max_frames=max_frames,
        report=lambda m: err.print(f"warning: {m}", highlight=False),
        outputs=outputs,
    )
    t = Table("object", "frames found", "held: found", "ms when run", "held: cm / deg", title=f"{s['frames']} frames")
    for name, e in s.get("per_object", {}).items():
        acc = e.get("accuracy")
        t.add_row(
            name,
            str(e["frames_found"]),
            f"{e['held_found']:.0%}" if "held_found" in e else "-",
            f"{e['run_ms']:.1f}" if "run_ms" in e else "-",
            f"{acc['position_cm_mean']:.2f} / {acc['orientation_deg_mean']:.2f}" if acc else "-",
        )
    console.print(t)
    if s["frames"]:
        console.print(
            f"{s['fps']:.1f} fps; presence {s['latency_ms']['presence']:.1f} ms per frame"
            + (f"; noclass frames with anything found: {s['noclass_any_found']:.0%}" if "noclass_frames" in s else ""),
            highlight=False,
        )
    console.print(
        f"poses: {out}; summary: {summary_path(out)}" + (f"; overlay: {overlay}" if overlay else ""), highlight=False
    )
    _print_outputs(s)


def _print_outputs(s: dict) -> None:
    for o in s["outputs"]:
        where = ", ".join(f"{k}: {v}" for k, v in o.items() if k != "frames")
        console.print(f"{where} ({o['frames']} frames)", highlight=False)


def _track_outputs(published, ros_bag, rosbridge, ros_version, rerun_output=None) -> list:
    """The outputs asked for, opened now so that a bad one fails before tracking starts; ``published()``
    makes what each ROS output sends (:class:`Published`, or :class:`LibraryPublished` for a library),
    ``rerun_output()`` the Rerun output."""
    from mfpose.tracker.outputs import RosBagOutput, RosbridgeOutput

    outputs = []
    try:
        if ros_bag is not None:
            outputs.append(RosBagOutput(ros_bag, published()))
        if rosbridge is not None:
            outputs.append(RosbridgeOutput(rosbridge, published(), ros_version))
        if rerun_output is not None:
            outputs.append(rerun_output())
    except BaseException:
        for o in outputs:
            o.close()
        raise
    return outputs


def _print_track_summary(s: dict) -> None:
    stages = ", ".join(f"{k} {v:.1f}" for k, v in s.get("latency_ms", {}).items())
    console.print(
        f"{s['frames']} frames tracked ({len(s['skipped'])} skipped, {s['lost']} lost) at {s.get('fps', 0):.1f} fps "
        f"({s['runtime']}; presence: {s['presence_signal']}; filter: {s['filter']}); mean ms: {stages}",
        highlight=False,
    )
    if "noclass_frames" in s:
        console.print(
            f"noclass frames flagged lost: {s['noclass_flagged_lost']:.0%} of {s['noclass_frames']}; "
            f"object frames flagged lost: {s.get('object_frames_lost', 0):.0%}",
            highlight=False,
        )
    if "accuracy" in s:
        t = Table(
            "poses",
            "n",
            "cm mean",
            "deg mean",
            "5cm/5°",
            "jitter cm",
            "jitter deg",
            "error jitter cm",
            "error jitter deg",
            title="Accuracy vs the labels (jitter: frame-to-frame change; error jitter: of the error)",
        )
        nan = float("nan")
        for key, a in s["accuracy"].items():
            j = s["jitter"][key]
            t.add_row(
                key,
                str(a["n"]),
                f"{a['position_cm_mean']:.2f}",
                f"{a['orientation_deg_mean']:.2f}",
                f"{a['acc_5cm_5deg']:.2f}",
                f"{j.get('jitter_cm', nan):.2f}",
                f"{j.get('jitter_deg', nan):.2f}",
                f"{a.get('error_jitter_cm', nan):.2f}",
                f"{a.get('error_jitter_deg', nan):.2f}",
            )
        console.print(t)


@app.command("export")
def export_cmd(
    run: Path = typer.Argument(..., help="Run folder with a trained Regressor."),
    out_dir: Path = typer.Argument(..., help="Folder for the exported networks (posenet.*, segmenter.*)."),
    format: Literal["onnx", "torchscript"] = typer.Option("onnx", help="onnx (onnxruntime) or torchscript."),
    image_size: str | None = image_size_option("HxW of the camera's frames (default: the run dataset's)."),
    segment: bool | None = typer.Option(
        None,
        "--segment/--no-segment",
        help="Export the Segmenter too (default: as `mfpose track`: for a segmented or segment-and-paste Regressor).",
    ),
) -> None:
    """Export a run's runtime networks (Regressor + presence head, Segmenter) for onnxruntime or TorchScript."""
    from mfpose.tracker import Tracker, TrackerError
    from mfpose.tracker.export import export_tracker

    try:
        tracker = Tracker.load(run, segment=segment)
        size = image_size or (tracker.camera.image_size if tracker.camera else None)
        if size is None:
            fail("the run's dataset is not here to say the image size: give --image-size HxW")
        with writing(out_dir):
            paths = export_tracker(tracker, out_dir, size, format)
    except (TrackerError, ValueError, OSError) as e:
        fail(str(e))
    console.print(
        f"exported for {size[0]}x{size[1]} images: " + ", ".join(str(p) for p in paths.values()), highlight=False
    )


@app.command("bench")
def bench_cmd(
    image_size: str = typer.Option("240x427", callback=_image_size, help="HxW of the frames."),
    configs: str = typer.Option(
        "thesis,fast,paste,refine,library",
        callback=_names,
        help="Configurations: thesis, fast, paste, refine, library (random weights).",
    ),
    run: Path | None = typer.Option(None, help="Time the trained networks of this run instead."),
    threads: int = typer.Option(2, min=1, help="torch / onnxruntime threads."),
    warmup: int = typer.Option(3, min=0, help="Untimed frames first."),
    repeats: int = typer.Option(20, min=1, help="Timed frames (the median is reported)."),
    export: bool = typer.Option(
        True, "--export/--no-export", help="Also time each configuration exported to ONNX on onnxruntime."
    ),
    matmul_size: int = typer.Option(
        2048, min=16, help="N of the N x N float32 matmul that measures the GFLOP/s ceiling."
    ),
    out: Path | None = typer.Option(None, "--out", help="JSON file to write."),
) -> None:
    """Frames per second, per-stage latency and GFLOP/s (vs a matmul ceiling) of the runtime configurations."""
    from mfpose.io import write_json
    from mfpose.tracker import TrackerError
    from mfpose.tracker.bench import CONFIGS, bench

    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        fail(f"--configs: unknown configuration {unknown[0]!r}; choose from {', '.join(CONFIGS)}")
    try:
        r = bench(
            image_size,
            configs,
            run,
            threads,
            warmup,
            repeats,
            export,
            matmul_size,
            report=lambda m: err.print(m, highlight=False),
        )
    except (TrackerError, ValueError, OSError) as e:
        fail(str(e))
    stages = ["preprocess", "segment", "regress", "refine", "filter"]
    weights = next(iter(r["configs"].values()))["weights"]
    t = Table(
        "config",
        "runtime",
        "fps",
        *(f"{s} ms" for s in stages),
        "total ms",
        "GFLOPs",
        "GFLOP/s",
        "of ceiling",
        title=f"{image_size[0]}x{image_size[1]}, batch 1, {threads} threads, {weights} weights; matmul ceiling "
        f"{r['matmul_gflops_ceiling']:.1f} GFLOP/s",
    )
    for name, c in r["configs"].items():
        if name == "library":
            continue  # its own table below
        ms = c["latency_ms"]
        t.add_row(
            name,
            c["runtime"],
            f"{c['fps']:.1f}",
            *(f"{ms[s]:.1f}" if s in ms else "-" for s in stages),
            f"{ms['total']:.1f}",
            f"{c['gflops']:.2f}",
            f"{c['achieved_gflops_per_s']:.1f}",
            f"{c['fraction_of_ceiling']:.0%}",
        )
    console.print(t)
    if "library" in r["configs"]:
        lib = r["configs"]["library"]
        t = Table("objects known", "present", "fps", "presence ms", "total ms", title="library (random weights)")
        for key, c in lib["by_size"].items():
            known, _, present, _ = key.split("_")
            t.add_row(
                known,
                present,
                f"{c['fps']:.1f}",
                f"{c['latency_ms']['presence']:.1f}",
                f"{c['latency_ms']['total']:.1f}",
            )
        console.print(t)
        console.print(
            f"library: 5 objects known vs 1, 1 present: {lib['fps_5_known_vs_1']:.0%} of the fps", highlight=False
        )
    for name, c in r["configs"].items():
        if "fps_redetect" in c:
            console.print(
                f"{name}: re-detection (refinement from the retrieved views too) "
                f"{c['latency_ms']['refine_redetect']:.1f} ms, {c['fps_redetect']:.1f} fps on such frames",
                highlight=False,
            )
    if out:
        write_json(out, r)
        console.print(f"wrote {out}")


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted; finished work is saved, run the same command again to resume")
        sys.exit(130)
    except OSError as e:  # an output path that cannot be written (permissions, a full disk, a file in the way)
        where = f"{e.filename}: " if e.filename else ""
        err.print(f"[bold red]error:[/] {where}{e.strerror or e}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
