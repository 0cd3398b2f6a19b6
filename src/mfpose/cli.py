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
err = Console(stderr=True)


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


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted; finished work is saved, run the same command again to resume")
        sys.exit(130)


if __name__ == "__main__":
    main()
