"""``mfpose data validate``: every problem of a dataset folder, one sentence each."""

from __future__ import annotations

from pathlib import Path

from mfpose.data.dataset import (
    HAND_DIR,
    Dataset,
    read_frames,
    read_hand_points,
    read_image_checked,
    read_info,
    read_rounds,
)
from mfpose.data.ground_truth import validate_ground_truth
from mfpose.data.schema import NEW_ENVIRONMENT_SPLITS, TRAINING_SPLITS, DatasetError


def validate_dataset(root: str | Path, check_images: bool = True) -> list[str]:
    """Every problem of a dataset folder, one sentence each (empty list: valid).

    Checks the three manifests, each row (numbers, NaN, unit quaternions, classes, splits, duplicate
    ids, paths that stay inside the folder), each round's frame count against ``rounds.json`` (a
    ``frames.csv`` cut short), every image (present, decodable, of the declared size), split leaks
    between rounds and environments, the robot's hand (``hand/``) and the simulator's ``truth.csv`` and
    ``gt_masks/`` where present.
    """
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: no such dataset folder"]
    try:
        info = read_info(root / "dataset.json")
    except DatasetError as e:
        return [str(e)]
    size = tuple(info["image_size"])
    problems: list[str] = []
    try:
        rounds = read_rounds(root / "rounds.json")
    except DatasetError as e:
        problems.append(str(e))
        rounds = []
    frames, row_problems = read_frames(root / "frames.csv", info["classes"])
    problems += row_problems
    if not frames and not row_problems:
        problems.append(f"{root / 'frames.csv'}: no frames")

    seen: dict[str, int] = {}
    for f in frames:
        seen[f.frame_id] = seen.get(f.frame_id, 0) + 1
    problems += [f"{root / 'frames.csv'}: frame_id {k!r} appears {n} times" for k, n in seen.items() if n > 1]

    round_frames: dict[tuple[str, int], list] = {}
    for f in frames:
        round_frames.setdefault((f.object, f.round), []).append(f)
    known_rounds = {(r.object, r.round) for r in rounds}
    for key, fs in sorted(round_frames.items()):
        if rounds and key not in known_rounds:
            problems.append(f"{root / 'rounds.json'}: no entry for round {key[1]} of {key[0]!r}")
        splits = {f.split for f in fs}
        if len({"train" if s in TRAINING_SPLITS else s for s in splits}) > 1:
            problems.append(f"{root / 'frames.csv'}: round {key[1]} of {key[0]!r} leaks across splits {sorted(splits)}")
    if not row_problems:  # a bad row is already named; do not count it again as a missing frame
        for r in rounds:
            expected = r.frames if r.frames is not None else r.reached if r.targets > 0 else None
            present = len(round_frames.get((r.object, r.round), []))
            if expected is not None and present != expected:
                problems.append(
                    f"{root / 'frames.csv'}: round {r.round} of {r.object!r} has {present} frames, "
                    f"rounds.json says {expected} (a cut or edited frames.csv?)"
                )
    split_of = {key: fs[0].split for key, fs in round_frames.items()}
    for r in rounds:  # test2's grasp must be new: no training round of the object may use it
        if r.grasp and split_of.get((r.object, r.round)) == "test2":
            seen = [
                t.round
                for t in rounds
                if t.object == r.object and t.grasp == r.grasp and split_of.get((t.object, t.round)) in TRAINING_SPLITS
            ]
            if seen:
                problems.append(
                    f"{root / 'rounds.json'}: test2's grasp {r.grasp!r} of {r.object!r} is also trained on "
                    f"(round {seen[0]}); test2 must be a new grasp"
                )
    train_envs = {f.environment for f in frames if f.split in TRAINING_SPLITS}
    for split in NEW_ENVIRONMENT_SPLITS:
        leaked = train_envs & {f.environment for f in frames if f.split == split}
        if leaked:
            problems.append(
                f"{root / 'frames.csv'}: environment {sorted(leaked)} appears in training splits and in {split}"
            )

    if check_images:
        ds = Dataset(root=root, info=info, frames=frames, rounds=rounds)
        for f in frames:
            try:
                read_image_checked(ds.image_path(f), size)
            except DatasetError as e:
                problems.append(f"{e} (frame_id {f.frame_id!r})" if f.frame_id not in str(e) else str(e))

    for path in sorted((root / HAND_DIR).glob("*.ply")):
        if path.stem not in info["classes"]:
            problems.append(f"{path}: the robot's hand as it held {path.stem!r}, which is not one of the classes")
        try:
            read_hand_points(path)
        except DatasetError as e:
            problems.append(str(e))
    problems += validate_ground_truth(root, frames, size, check_images)
    return problems
