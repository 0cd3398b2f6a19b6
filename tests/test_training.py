"""The trainers' shared step loop and progress display."""

import io

from mfpose.training import StageProgress, train_steps


def run(start, iterations, every, stop_after=None):
    steps, saves = [], []
    with StageProgress(show=False) as prog:
        reached = train_steps(
            lambda i: steps.append(i) or {"loss": 1.0 / (i + 1)},
            start,
            iterations,
            every,
            lambda n, done: saves.append((n, done)),
            prog,
            "training",
            stop_after,
        )
    return reached, steps, saves


def test_steps_checkpoints_and_a_stop_part_way():
    assert run(0, 7, 3) == (7, list(range(7)), [(3, False), (6, False), (7, True)])
    assert run(0, 7, 3, stop_after=4) == (4, [0, 1, 2, 3], [(3, False), (4, False)])  # saved where it stopped
    assert run(4, 7, 3) == (7, [4, 5, 6], [(6, False), (7, True)])  # the resume takes the steps left
    assert run(7, 7, 3) == (7, [], [])  # finished: nothing to do


def test_a_log_line_every_so_often_off_a_terminal():
    out = io.StringIO()  # not a terminal: no bar, plain lines
    with StageProgress(show=True, log_every_s=0.0, stream=out) as prog:
        train_steps(lambda i: {"loss": 0.5}, 0, 3, 10, lambda n, done: None, prog, "training X")
    lines = out.getvalue().splitlines()
    assert lines[0] == "training X  loss 0.500: 1/3" and lines[-1].endswith(": 3/3")
    quiet = io.StringIO()
    with StageProgress(show=True, log_every_s=3600.0, stream=quiet) as prog:
        prog.stage("loading images", 5)
        prog.advance(5)
    assert quiet.getvalue() == "loading images: 5/5\n"  # the final line only
