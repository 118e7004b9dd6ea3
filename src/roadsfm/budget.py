"""A wall-clock budget for a whole training command (the quickstart's 20 minutes): world generation, the
sanity check, training, the final validation and its checkpoints all fit inside it. Lightning's Timer
(`trainer.max_time`) counts the training loop alone, so a slow world or a slow validation overran it.
BudgetDecay lowers the learning rate once a fraction of that budget has passed."""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections import deque
from collections.abc import Callable
from datetime import timedelta

from lightning.pytorch import Callback

log = logging.getLogger(__name__)

# A validation batch is a forward pass without a backward: 0.26 of a training step on the quickstart (1.3 s
# against 5.0 s, float32 on a 2-core Xeon), rounded up. Used only before any validation has been timed.
VALIDATION_BATCH_PER_STEP = 0.5
STEP_WINDOW = 20  # the step time is the median of this many recent steps

_command_start: float | None = None  # time.monotonic() at the command's start (train.py); the next budget takes it


def parse_duration(value, name: str = "total") -> float:
    """Seconds in `value`: 'DD:HH:MM:SS' (Lightning's max_time format) or 'HH:MM:SS', a number of seconds
    or a timedelta.

    >>> parse_duration("00:00:20:00"), parse_duration("02:00:00")
    (1200.0, 7200.0)
    """
    if isinstance(value, timedelta):
        seconds = value.total_seconds()
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        seconds = float(value)
    elif isinstance(value, str):
        parts = value.split(":")
        try:
            if len(parts) not in (3, 4):
                raise ValueError
            days, hours, minutes, secs = (float(p) for p in ["0"] * (4 - len(parts)) + parts)
        except ValueError:
            raise ValueError(f"{name} must be 'DD:HH:MM:SS' (e.g. '00:00:20:00'), 'HH:MM:SS' or seconds, "
                             f"got {value!r}") from None
        seconds = ((days * 24 + hours) * 60 + minutes) * 60 + secs
    else:
        raise ValueError(f"{name} must be 'DD:HH:MM:SS', 'HH:MM:SS' or a number of seconds, got {value!r}")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"{name} must be a positive duration, got {value!r}")
    return seconds


def mark_command_start(when: float | None = None) -> None:
    """Record when the command started (a time.monotonic() value; now if None). The next TimeBudget built with
    since="command" counts from it, and only that one: train.py marks its start once, at import."""
    global _command_start
    _command_start = time.monotonic() if when is None else float(when)


class TimeBudget(Callback):
    """Stops training early enough that the command ends within `total`, final validation and checkpoints included.

    After each optimizer step, and after each validation, training goes on only if what is left of the budget
    covers one more step, one more validation (with the checkpoint writes that follow it) and `margin_s` for the
    end-of-training checkpoint and teardown. The step time is the median of the last 20 steps; the validation's
    is the last one measured (from its start to the next training step), or, before the first, an estimate from
    the sanity check: its first batch once, with the one-off costs it carries, and its later batches' median
    time for each further validation batch (trainer.num_sanity_val_steps >= 2; with one sanity batch, that
    batch's time for every batch).

    total: 'DD:HH:MM:SS' or seconds. since: "command" counts from the command's start where train.py marked
    it (mark_command_start) for the first budget built after the mark (a single run: imports and world
    generation included), and from construction otherwise (each job after the first of a Hydra multirun,
    or train() called from a notebook); "job" always counts from construction.
    A run resumed from a checkpoint gets a new budget: this is the command's time, not the training's.
    """

    def __init__(self, total="00:00:20:00", margin_s: float = 20.0, since: str = "command",
                 clock: Callable[[], float] = time.monotonic) -> None:
        global _command_start
        self.total_s = parse_duration(total, "callbacks.time_budget.total")
        if not (isinstance(margin_s, (int, float)) and math.isfinite(margin_s) and 0 <= margin_s < self.total_s):
            raise ValueError(f"callbacks.time_budget.margin_s must be >= 0 and below the total ({self.total_s:.0f} s), "
                             f"got {margin_s!r}")
        if since not in ("command", "job"):
            raise ValueError(f"callbacks.time_budget.since must be 'command' or 'job', got {since!r}")
        self.margin_s = float(margin_s)
        self._clock = clock
        self._start = clock()
        if since == "command" and _command_start is not None:
            self._start, _command_start = min(_command_start, self._start), None
        self._steps: deque[float] = deque(maxlen=STEP_WINDOW)
        self._last_step_end: float | None = None
        self._val_start: float | None = None
        self._val_s: float | None = None
        self._sanity_estimate: tuple[float, float] | None = None  # (first batch, each later batch) of the sanity check
        self._batch_ends: list[float] = []  # when each batch of the sanity check ended
        self.stop_reason: str | None = None

    # --- the figures ---------------------------------------------------------------------------------
    def elapsed(self) -> float:
        return self._clock() - self._start

    def step_seconds(self) -> float | None:
        return statistics.median(self._steps) if self._steps else None

    def validation_seconds(self, trainer) -> float:
        """The expected cost of one more validation, with its checkpoint writes."""
        if not getattr(trainer, "enable_validation", False):
            return 0.0
        if self._val_s is not None:
            return self._val_s
        batches = _validation_batches(trainer)
        if self._sanity_estimate is None:
            return VALIDATION_BATCH_PER_STEP * (self.step_seconds() or 0.0) * batches
        first, later = self._sanity_estimate
        return first + later * (batches - 1) if batches else 0.0

    def time_remaining(self, trainer=None) -> float:
        """Training time left: the budget less the elapsed time, one validation and the margin."""
        val = self.validation_seconds(trainer) if trainer is not None else (self._val_s or 0.0)
        return max(self.total_s - self.elapsed() - val - self.margin_s, 0.0)

    # --- hooks -------------------------------------------------------------------------------------------
    def on_train_start(self, trainer, pl_module) -> None:
        self._last_step_end = self._clock()
        spent = self.elapsed()
        if spent + self.margin_s >= self.total_s:
            log.warning("the time budget (callbacks.time_budget.total, %.0f s) was spent before training started "
                        "(%.0f s: world generation, setup and the sanity check); training stops after its first step. "
                        "Raise the budget to train.", self.total_s, spent)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if self._val_start is not None:  # the validation just run, with the checkpoints written after it
            now = self._clock()
            self._val_s, self._val_start, self._last_step_end = now - self._val_start, None, now

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        now = self._clock()
        if self._last_step_end is not None:
            self._steps.append(now - self._last_step_end)
        self._last_step_end = now
        self._check(trainer, "after step")

    def on_validation_start(self, trainer, pl_module) -> None:
        self._val_start = self._clock()
        self._batch_ends = []

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if trainer.sanity_checking:
            self._batch_ends.append(self._clock())

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking:  # its batch count is num_sanity_val_steps: keep the time a batch
            if self._batch_ends and self._val_start is not None:
                self._sanity_estimate = _sanity_batches(self._val_start, self._batch_ends, self._clock())
                log.info("time budget: the sanity check puts a validation at %.0f s (its first batch %.1f s, "
                         "then %.1f s a batch)", self.validation_seconds(trainer), *self._sanity_estimate)
            self._val_start = None
            return
        # Would one more step and another validation still fit? If not, this validation is the last.
        if not trainer.should_stop:
            self._check(trainer, "after the validation at step", val_s=self._val_s_so_far())

    def _val_s_so_far(self) -> float:
        measured = self._clock() - self._val_start if self._val_start is not None else 0.0
        return max(measured, self._val_s or 0.0)

    def _check(self, trainer, where: str, val_s: float | None = None) -> None:
        step = self.step_seconds()
        val = self.validation_seconds(trainer) if val_s is None else val_s
        needed = (step or 0.0) + val + self.margin_s
        stop = self.total_s - self.elapsed() < needed
        stop = bool(trainer.strategy.broadcast(stop))
        if stop and not trainer.should_stop:
            self.stop_reason = (f"time budget: stopping {where} {trainer.global_step}, {self.elapsed():.0f} s of "
                                f"{self.total_s:.0f} s used; a step takes {step or 0.0:.1f} s, a validation "
                                f"{val:.0f} s, and {self.margin_s:.0f} s are kept for the end")
            log.info(self.stop_reason)
        trainer.should_stop = trainer.should_stop or stop


class BudgetDecay(Callback):
    """Multiplies every optimizer's learning rate by `gamma` once, at the first training batch after `at` of the
    time budget (callbacks.time_budget) has passed.

    The paper trains 20 epochs from lr 1e-4 with Monodepth2's step decay (conf/optim: x0.1 after epoch 15, 75 %
    of training). A run bounded by time ends before epoch 15 (`experiment=long`'s 2.5 hours on 2 cores end in
    epoch 8), so that decay never comes; this one comes at a fraction of the budget instead, and conf/optim's
    scheduler still applies on top of it. Whether it has decayed is saved in checkpoints: a resumed run does
    not decay again (its optimizer's learning rate comes back from the checkpoint already decayed), and one
    resumed before the decay decays at `at` of its own budget (a resumed command gets a new budget).
    """

    def __init__(self, at: float = 0.9, gamma: float = 0.1) -> None:
        if not _between_0_and_1(at):
            raise ValueError(f"callbacks.budget_decay.at must be a fraction of the time budget in (0, 1), got {at!r}")
        if not _between_0_and_1(gamma):
            raise ValueError(f"callbacks.budget_decay.gamma must be a factor in (0, 1), got {gamma!r}")
        self.at, self.gamma = float(at), float(gamma)
        self.decayed_at_step: int | None = None
        self._budget: TimeBudget | None = None

    def setup(self, trainer, pl_module, stage: str) -> None:
        if stage != "fit":
            return
        budgets = [c for c in trainer.callbacks if isinstance(c, TimeBudget)]
        if not budgets:
            raise ValueError("callbacks.budget_decay decays at a fraction of the time budget, and this run has none: "
                             "add callbacks.time_budget, or remove the decay with ~callbacks.budget_decay")
        self._budget = budgets[0]

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if self.decayed_at_step is not None or self._budget is None:
            return
        due = self._budget.elapsed() >= self.at * self._budget.total_s
        if not bool(trainer.strategy.broadcast(due)):  # rank 0's clock decides, as the budget's stop does
            return
        for optimizer in trainer.optimizers:
            for group in optimizer.param_groups:
                group["lr"] *= self.gamma
        self.decayed_at_step = trainer.global_step
        log.info("learning rate x%g from step %d: %.0f s of the %.0f s budget passed (callbacks.budget_decay.at %g)",
                 self.gamma, trainer.global_step, self._budget.elapsed(), self._budget.total_s, self.at)

    def state_dict(self) -> dict:
        return {"decayed_at_step": self.decayed_at_step}

    def load_state_dict(self, state_dict: dict) -> None:
        self.decayed_at_step = state_dict.get("decayed_at_step")


def _between_0_and_1(value) -> bool:
    """Whether `value` is a number (not a bool) strictly between 0 and 1."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < 1


def _sanity_batches(start: float, batch_ends: list[float], end: float) -> tuple[float, float]:
    """(first batch, each later batch) in seconds from a sanity check that started at `start`, ended its
    batches (one at least) at `batch_ends` and ended at `end`.

    The first batch carries one-off costs (the loader's workers starting, the compiled photometric loss's
    first call, the validation panels: 10.5 s against about 2.4 s for a later batch of the quickstart on the
    AVX-512 Xeon). It counts once, with the time after the last batch: leaving it out underestimated a real
    validation (44 s against 64 s on a 2-core AMD EPYC), counting it in every batch overestimated one 4x.
    A later batch is the median of the batches after the first. With one batch, it is both (the whole
    sanity check, its end included)."""
    if len(batch_ends) < 2:
        whole = (end - start) / len(batch_ends)
        return whole, whole
    later = statistics.median(b - a for a, b in zip(batch_ends, batch_ends[1:]))
    return batch_ends[0] - start + (end - batch_ends[-1]), later


def _validation_batches(trainer) -> int:
    """Batches one validation runs (after Lightning's limit_val_batches), 0 where unknown."""
    counts = getattr(trainer, "num_val_batches", None) or []
    return int(sum(c for c in counts if math.isfinite(c)))
