"""Progress that reads where there is no terminal (nohup, SLURM, CI logs): the bars on a terminal, else a
plain log line every N steps or items, with the rate and the time left."""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Iterable, Iterator

from lightning.pytorch.callbacks import ProgressBar, RichProgressBar, Timer

from roadsfm.budget import TimeBudget

log = logging.getLogger(__name__)


def stdout_is_terminal() -> bool:
    return sys.stdout.isatty()


def format_duration(seconds: float | None) -> str:
    """'1:02:03' for 3723 s; '?' when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


def progress_bar(every_n_steps: int = 50, terminal: bool | None = None) -> ProgressBar:
    """The training progress callback: Lightning's rich bar on a terminal, PlainProgressBar otherwise.

    terminal: None asks whether stdout is a terminal.
    """
    _check_every(every_n_steps)
    if terminal is None:
        terminal = stdout_is_terminal()
    return RichProgressBar() if terminal else PlainProgressBar(every_n_steps)


def _check_every(every_n_steps) -> None:
    if not (isinstance(every_n_steps, int) and every_n_steps >= 1):
        raise ValueError(f"callbacks.progress_bar.every_n_steps must be an integer >= 1, got {every_n_steps!r}")


def _batch_size(batch) -> int:
    if isinstance(batch, dict):
        batch = next(iter(batch.values()))
    elif isinstance(batch, (list, tuple)):
        batch = batch[0]
    return int(batch.shape[0])


class PlainProgressBar(ProgressBar):
    """One log line every `every_n_steps` optimizer steps: epoch, step, loss, images/s and the time left.

    images/s counts every process's images over the steps since the previous line; the time left is the
    mean time per step since training started (validation included) times the steps left, or what is left
    of trainer.max_time or of the command's time budget (roadsfm.budget) where that ends training sooner.
    """

    def __init__(self, every_n_steps: int = 50) -> None:
        super().__init__()
        _check_every(every_n_steps)
        self.every_n_steps = every_n_steps
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    def on_train_start(self, trainer, pl_module) -> None:
        self._start_time = self._last_time = time.monotonic()
        self._start_step = self._last_step = trainer.global_step
        self._images = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._images += _batch_size(batch)
        step = trainer.global_step
        if not (self._enabled and trainer.is_global_zero) or step == self._last_step or step % self.every_n_steps:
            return
        now = time.monotonic()
        rate = self._images * trainer.world_size / max(now - self._last_time, 1e-9)
        log.info(self.line(trainer, step, rate, now))
        self._last_time, self._last_step, self._images = now, step, 0

    def line(self, trainer, step: int, images_per_s: float, now: float) -> str:
        total = trainer.estimated_stepping_batches
        seconds_per_step = (now - self._start_time) / max(step - self._start_step, 1)
        left = seconds_per_step * (total - step) if math.isfinite(total) else None
        for remaining in _time_limits(trainer):
            left = remaining if left is None else min(left, remaining)
        loss = trainer.callback_metrics.get("train/loss")
        epochs = f"/{trainer.max_epochs}" if trainer.max_epochs and trainer.max_epochs > 0 else ""
        steps = f"/{int(total)}" if math.isfinite(total) else ""
        loss_text = f"{float(loss):.4f}" if loss is not None else "?"
        return (f"epoch {trainer.current_epoch}{epochs} step {step}{steps} loss {loss_text} "
                f"{images_per_s:.2f} images/s ETA {format_duration(left)}")

    def on_validation_end(self, trainer, pl_module) -> None:
        if not (self._enabled and trainer.is_global_zero) or trainer.sanity_checking:
            return
        loss = trainer.callback_metrics.get("val/loss")
        log.info("epoch %d step %d validation: val/loss %s", trainer.current_epoch, trainer.global_step,
                 f"{float(loss):.4f}" if loss is not None else "?")


def _time_limits(trainer) -> list[float]:
    """Training seconds left under trainer.max_time (Timer) and under the command's TimeBudget, where set."""
    out = []
    for c in trainer.callbacks:
        if isinstance(c, Timer) and c.time_remaining() is not None:
            out.append(c.time_remaining())
        elif isinstance(c, TimeBudget):
            out.append(c.time_remaining(trainer))
    return out


class PlainCounter:
    """tqdm's update/close for a loop where there is no terminal: a log line every `every_n` items."""

    def __init__(self, total: int | None, desc: str, every_n: int, unit: str = "frames") -> None:
        self.total, self.desc, self.every_n, self.unit = total, desc, max(int(every_n), 1), unit
        self.done = self._last_logged = 0
        self._start = time.monotonic()

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.done - self._last_logged >= self.every_n or (self.total is not None and self.done == self.total):
            elapsed = time.monotonic() - self._start
            rate = self.done / max(elapsed, 1e-9)
            left = (self.total - self.done) / rate if self.total is not None and rate > 0 else None
            of = f"/{self.total}" if self.total is not None else ""
            log.info("%s: %d%s %s, %.2f %s/s, ETA %s", self.desc, self.done, of, self.unit, rate, self.unit,
                     format_duration(left))
            self._last_logged = self.done

    def close(self) -> None:
        pass


def counter(total: int | None, desc: str, enabled: bool = True, every_n: int = 100, unit: str = "frames"):
    """A progress counter with tqdm's update/close: a tqdm bar on a terminal, PlainCounter lines otherwise."""
    if not stdout_is_terminal():
        return PlainCounter(total, desc, every_n, unit) if enabled else _Silent()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, disable=not enabled)


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def track(iterable: Iterable, total: int | None, desc: str, enabled: bool = True, every_n: int = 100,
          unit: str = "frames", size=lambda item: 1) -> Iterator:
    """Iterate `iterable`, counting size(item) per item on a `counter`."""
    bar = counter(total, desc, enabled, every_n, unit)
    try:
        for item in iterable:
            yield item
            bar.update(size(item))
    finally:
        bar.close()
