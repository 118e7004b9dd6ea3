"""Progress without a terminal: plain lines with epoch, step, loss, images/s and the time left."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.callbacks import RichProgressBar

from roadsfm import progress
from roadsfm.progress import PlainCounter, PlainProgressBar, format_duration, progress_bar


def fake_trainer(step: int, total: int = 100, **kw) -> SimpleNamespace:
    base = dict(global_step=step, estimated_stepping_batches=total, callbacks=[], max_epochs=5, current_epoch=1,
                world_size=1, is_global_zero=True, sanity_checking=False,
                callback_metrics={"train/loss": torch.tensor(0.25)})
    return SimpleNamespace(**(base | kw))


def test_the_rich_bar_on_a_terminal_and_plain_lines_elsewhere():
    assert isinstance(progress_bar(10, terminal=True), RichProgressBar)
    bar = progress_bar(10, terminal=False)
    assert isinstance(bar, PlainProgressBar) and bar.every_n_steps == 10


def test_durations_read_as_hours_minutes_seconds():
    assert (format_duration(3723), format_duration(59.6), format_duration(None)) == ("1:02:03", "0:01:00", "?")


def test_a_line_every_n_steps_with_epoch_step_loss_rate_and_eta(monkeypatch, caplog):
    clock = iter([0.0, 10.0, 20.0, 30.0])
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    bar = PlainProgressBar(every_n_steps=2)
    bar.on_train_start(fake_trainer(0), None)
    batch = {"image": torch.zeros(4, 3, 3, 8, 8)}
    with caplog.at_level(logging.INFO, logger="roadsfm.progress"):
        for step in (1, 2, 3, 4):  # lines at steps 2 and 4 only
            if step % 2 == 0:
                bar.on_train_batch_end(fake_trainer(step), None, None, batch, step - 1)
            else:
                bar._images += 4  # an odd step: counted, no line (the clock is read for lines only)
    lines = [r.getMessage() for r in caplog.records]
    # 8 images in the 10 s between lines; 5 s a step since the start: 98 then 96 steps left
    assert lines == [
        "epoch 1/5 step 2/100 loss 0.2500 0.80 images/s ETA 0:08:10",
        "epoch 1/5 step 4/100 loss 0.2500 0.80 images/s ETA 0:08:00",
    ]


def test_the_eta_is_cut_to_what_max_time_leaves():
    from lightning.pytorch.callbacks import Timer

    timer = Timer(duration="00:00:01:00")
    timer.time_remaining = lambda stage=None: 42.0
    bar = PlainProgressBar(every_n_steps=1)
    bar._start_time, bar._start_step = 0.0, 0
    assert bar.line(fake_trainer(10, callbacks=[timer]), 10, 1.0, now=100.0).endswith("ETA 0:00:42")


def test_the_eta_is_cut_to_what_the_commands_time_budget_leaves():
    from roadsfm.budget import TimeBudget

    clock = iter([0.0] + [100.0] * 4)  # built at 0 s, read at 100 s
    budget = TimeBudget(total=300, margin_s=20.0, since="job", clock=lambda: next(clock))
    budget._val_s = 30.0
    bar = PlainProgressBar(every_n_steps=1)
    bar._start_time, bar._start_step = 0.0, 0
    trainer = fake_trainer(10, callbacks=[budget], enable_validation=True)
    assert bar.line(trainer, 10, 1.0, now=100.0).endswith("ETA 0:02:30")  # 300 - 100 - 30 - 20 s


def test_evaluation_loops_log_every_n_items_with_rate_and_eta(monkeypatch, caplog):
    clock = iter([0.0, 5.0, 10.0])
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    counter = PlainCounter(total=300, desc="sequence 09", every_n=100)
    with caplog.at_level(logging.INFO, logger="roadsfm.progress"):
        for _ in range(3):
            counter.update(50)  # one line when 100 frames are done (at 5 s); 150 is not yet the next
    assert [r.getMessage() for r in caplog.records] == ["sequence 09: 100/300 frames, 20.00 frames/s, ETA 0:00:10"]


@pytest.mark.parametrize("every", [0, 2.5])
def test_every_n_steps_must_be_a_positive_integer(every):
    with pytest.raises(ValueError, match="callbacks.progress_bar.every_n_steps"):
        PlainProgressBar(every)
