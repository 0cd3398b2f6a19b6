"""What the three trainers (Labeler, Segmenter, Regressor) share: the step loop and the progress display.

:func:`train_steps` runs a stage's ``step`` function from the step it resumed at to ``iterations``,
saves a checkpoint every ``checkpoint_every`` steps, at the end and when stopped early, and shows
the running losses. The checkpoint itself is :func:`mfpose.io.save_stage_checkpoint`'s one schema;
a resumed run is exact because every random draw comes from generators saved in it.

:class:`StageProgress` is a rich bar on a terminal and, elsewhere (a log file, CI), one plain line
every ``log_every_s`` seconds, so that a long run shows it is alive without filling the log.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path


class StageProgress:
    """Progress of one stage; a context manager. ``stage`` starts a phase, ``advance`` moves it on.

    ``show=False`` shows nothing (tests, the non-zero ranks of a DDP run).
    """

    def __init__(self, show: bool = True, log_every_s: float = 30.0, stream=None):
        self.show, self.log_every_s, self.stream = show, log_every_s, stream or sys.stderr
        self.bar, self.task = None, None
        self.description, self.total, self.completed, self.last_log = "", 0, 0, 0.0

    def __enter__(self) -> StageProgress:
        if self.show and self.stream.isatty():
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
            ).__enter__()
        return self

    def __exit__(self, *exc) -> bool:
        if self.bar is not None:
            self.bar.__exit__(*exc)
        elif self.show and self.total and exc[0] is None:
            self._log()
        return False

    def stage(self, description: str, total: int, completed: int = 0) -> None:
        """Start a phase of ``total`` units (``completed`` of them already done, e.g. before a resume)."""
        self.description, self.total, self.completed = description, total, completed
        if self.bar is not None:
            if self.task is None:
                self.task = self.bar.add_task(description, total=total, completed=completed)
            else:
                self.bar.update(self.task, description=description, total=total, completed=completed)
        self.last_log = time.monotonic()

    def advance(self, n: int = 1, description: str | None = None) -> None:
        self.completed += n
        self.description = description or self.description
        if self.bar is not None:
            self.bar.update(self.task, advance=n, description=self.description)
        elif self.show and time.monotonic() - self.last_log >= self.log_every_s:
            self._log()

    def _log(self) -> None:
        print(f"{self.description}: {self.completed}/{self.total}", file=self.stream, flush=True)
        self.last_log = time.monotonic()


def checkpoint_to_resume(
    path: Path,
    load: Callable[[Path], dict],
    cfg,
    classes: list[str],
    error: type[Exception],
    stage: str,
    describe: Callable,
) -> tuple[dict | None, object]:
    """``(checkpoint or None, config to train with)`` for a run whose checkpoint may be at ``path``.

    A run resumes with the settings it was started with (the checkpoint's config); a checkpoint of
    another model (``cfg.model_key()`` or ``classes`` differ) is refused with ``error``, which names
    both (``describe(config)``) and ``stage`` ("labeler", "Segmenter").
    """
    if not Path(path).is_file():
        return None, cfg
    state = load(path)
    old = state["config"]
    if old.model_key() != cfg.model_key() or state["classes"] != classes:
        raise error(
            f"{path}: a checkpoint of another {stage} ({describe(old)}) is in this run; use another RUN "
            f"folder or delete {path} to train {describe(cfg)}"
        )
    return state, old


def exponential_decay(optimizer, final_fraction: float, iterations: int):
    """The scheduler that takes every rate of ``optimizer`` to ``final_fraction`` of itself in ``iterations`` steps."""
    import torch

    return torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=final_fraction ** (1.0 / max(1, iterations)))


def check_finite(loss, step: int, error: type[Exception], hint: str) -> None:
    """``error`` with one sentence when ``loss`` (a scalar tensor) is NaN or infinite."""
    if not bool(loss.isfinite()):
        raise error(f"training diverged at step {step} (loss {loss.item()}); {hint}")


def train_steps(
    step: Callable[[int], dict[str, float]],
    start: int,
    iterations: int,
    checkpoint_every: int,
    save: Callable[[int, bool], None],
    progress: StageProgress,
    description: str,
    stop_after: int | None = None,
) -> int:
    """Run ``step(i)`` for ``i`` from ``start`` to ``iterations - 1``; returns the step reached.

    ``step`` takes one optimiser step and returns the values to show (``{"loss": 0.12, ...}``, shown
    as running means). ``save(steps_done, finished)`` is called every ``checkpoint_every`` steps, at
    ``iterations`` and when ``stop_after`` steps of this call are done (tests simulate an interruption
    with it); a run resumed from that checkpoint continues exactly.
    """
    progress.stage(description, iterations, start)
    done, running = start, {}
    while done < iterations:
        shown = step(done)
        done += 1
        running = {k: v if k not in running else 0.9 * running[k] + 0.1 * v for k, v in shown.items()}
        progress.advance(1, "  ".join([description, *(f"{k} {v:.3f}" for k, v in running.items())]))
        finished = done >= iterations
        interrupted = stop_after is not None and done - start >= stop_after and not finished
        if finished or interrupted or done % checkpoint_every == 0:
            save(done, finished)
        if interrupted:
            break
    return done


__all__ = ["StageProgress", "checkpoint_to_resume", "exponential_decay", "check_finite", "train_steps"]
