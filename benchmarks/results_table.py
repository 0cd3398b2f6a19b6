"""Print a markdown table of the pose errors of regressor runs: python benchmarks/results_table.py RUN..."""

import json
import sys
from pathlib import Path

SPLITS = ("train", "test", "test2_bg", "test2")
print("| run | " + " | ".join(f"{s} cm / deg" for s in SPLITS) + " | test mean-pose baseline cm / deg |")
print("|---|" + "---|" * (len(SPLITS) + 1))
for run in sys.argv[1:]:
    m = json.loads((Path(run) / "metrics.json").read_text())
    cells = [
        f"{m['splits'][s]['position_cm_mean']:.2f} / {m['splits'][s]['orientation_deg_mean']:.1f}"
        if s in m["splits"]
        else "-"
        for s in SPLITS
    ]
    b = m["mean_pose_baseline"]["test"]
    print(
        f"| {Path(run).name} | "
        + " | ".join(cells)
        + f" | {b['position_cm_mean']:.2f} / {b['orientation_deg_mean']:.1f} |"
    )
