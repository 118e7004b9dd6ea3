"""The command's time budget: training stops early enough that the final validation and the end fit inside it."""

from __future__ import annotations

import importlib.util
import logging

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset
from train_helpers import REPO

from roadsfm import budget
from roadsfm.budget import BudgetDecay, TimeBudget, parse_duration


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class TimedModel(L.LightningModule):
    """A linear model whose setup, steps and validation batches cost fixed simulated seconds."""

    def __init__(self, clock: FakeClock, setup_s: float, step_s: float, val_batch_s: float) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(4, 1)
        self.clock, self.setup_s, self.step_s, self.val_batch_s = clock, setup_s, step_s, val_batch_s
        self.validations = 0  # full validations, the sanity check not counted
        self.first_val_batch_extra_s = 0.0
        self.lrs: list[float] = []  # the learning rate each training step ran with

    def setup(self, stage: str) -> None:  # where the synthetic world is generated
        self.clock.now += self.setup_s

    def training_step(self, batch, batch_idx):
        self.lrs.append(self.trainer.optimizers[0].param_groups[0]["lr"])
        self.clock.now += self.step_s
        return self.layer(batch[0]).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        self.clock.now += self.val_batch_s + self.first_val_batch_extra_s
        self.first_val_batch_extra_s = 0.0  # a one-off cost: the loader's workers starting, a compile

    def on_validation_epoch_end(self) -> None:
        if not self.trainer.sanity_checking:
            self.validations += 1

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def fit(tmp_path, total: float | None, setup_s: float = 50.0, step_s: float = 10.0, val_batch_s: float = 3.0,
        sanity_steps: int = 1, first_val_batch_extra_s: float = 0.0, callbacks=(), max_epochs: int = 100,
        model_class=None):
    """Epochs of 6 steps, a validation of 4 batches after each, a sanity check of `sanity_steps` batches (the first
    costing `first_val_batch_extra_s` more), with `callbacks` after the budget (none with total None), of a
    `model_class` (TimedModel's signature; TimedModel if None); returns model, trainer, clock, budget."""
    clock = FakeClock()
    timer = TimeBudget(total=total, margin_s=5.0, since="job", clock=clock) if total is not None else None
    model = (model_class or TimedModel)(clock, setup_s, step_s, val_batch_s)
    model.first_val_batch_extra_s = first_val_batch_extra_s
    data = DataLoader(TensorDataset(torch.randn(24, 4)), batch_size=4)
    trainer = L.Trainer(max_epochs=max_epochs, limit_train_batches=6, limit_val_batches=4,
                        num_sanity_val_steps=sanity_steps, callbacks=[c for c in (timer, *callbacks) if c is not None],
                        logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, accelerator="cpu", default_root_dir=tmp_path)
    trainer.fit(model, train_dataloaders=data, val_dataloaders=data)
    return model, trainer, clock, timer


def test_training_stops_mid_epoch_leaving_room_for_the_final_validation(tmp_path):
    # setup 50 s + sanity 3 s; steps at 63..113, epoch validation 12 s (to 125), steps at 135..175:
    # after step 11 (t = 175) 25 s are left, less than a step + a validation + the margin (10 + 12 + 5)
    model, trainer, clock, timer = fit(tmp_path, total=200)
    assert trainer.global_step == 11
    assert model.validations == 2  # the epoch's and the final one Lightning runs on stopping
    assert clock.now == pytest.approx(187.0) and clock.now <= 200 - 5
    assert "stopping after step 11," in timer.stop_reason


def test_a_validation_without_room_for_one_more_is_the_last(tmp_path):
    # after epoch 0's validation (t = 125) 25 s are left of 150: no further step, no second validation
    model, trainer, clock, timer = fit(tmp_path, total=150)
    assert trainer.global_step == 6 and model.validations == 1
    assert clock.now == pytest.approx(125.0)
    assert "stopping after the validation at step 6," in timer.stop_reason


def test_before_any_validation_the_sanity_check_estimates_one(tmp_path):
    # total 100: after step 3 (t = 83) 17 s are left; the estimate is 4 batches x 3 s from the sanity check
    model, trainer, clock, timer = fit(tmp_path, total=100)
    assert trainer.global_step == 3 and model.validations == 1
    assert clock.now == pytest.approx(95.0) and clock.now <= 100 - 5


def test_the_sanity_checks_first_batch_and_its_one_off_costs_count_once_in_the_estimate(tmp_path):
    # setup 50 s, a 2-batch sanity check whose first batch costs 30 s more (33 + 3 s, to t = 86), steps of 10 s:
    # the estimate is the first batch once and the later batch's 3 s for each of the other 3: 42 s. After step 2
    # (t = 106) 64 s are left, enough for a step, that validation and the margin (57 s); after step 3 (t = 116)
    # 54 s are not. Counting the first batch's costs in every batch (4 x 18 s) would stop after step 1; leaving
    # them out (4 x 3 s) would train on to the epoch's end.
    model, trainer, clock, timer = fit(tmp_path, total=170, sanity_steps=2, first_val_batch_extra_s=30.0)
    assert trainer.global_step == 3 and model.validations == 1
    assert "stopping after step 3," in timer.stop_reason and "a validation 42 s" in timer.stop_reason
    assert clock.now == pytest.approx(128.0)
    # with a single sanity batch there is nothing else to go by: its whole time counts for every batch
    model, trainer, clock, timer = fit(tmp_path, total=130, first_val_batch_extra_s=30.0)
    assert trainer.global_step == 1 and "a validation 132 s" in timer.stop_reason


def test_the_sanity_check_says_what_it_estimates(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="roadsfm.budget"):
        fit(tmp_path, total=170, sanity_steps=2, first_val_batch_extra_s=30.0)
    assert any("the sanity check puts a validation at 42 s (its first batch 33.0 s, then 3.0 s a batch)"
               in r.getMessage() for r in caplog.records)


def test_a_budget_spent_before_training_trains_one_step_and_says_so(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="roadsfm.budget"):
        model, trainer, clock, timer = fit(tmp_path, total=40)
    assert trainer.global_step == 1 and model.validations == 1
    assert any("callbacks.time_budget.total" in r.getMessage() for r in caplog.records)


def test_the_time_left_for_training_leaves_out_a_validation_and_the_margin():
    clock = FakeClock()
    timer = TimeBudget(total=100, margin_s=5.0, since="job", clock=clock)
    clock.now = 30.0
    timer._val_s = 12.0
    assert timer.time_remaining() == pytest.approx(100 - 30 - 12 - 5)
    clock.now = 99.0
    assert timer.time_remaining() == 0.0


def test_the_first_budget_after_the_commands_mark_counts_from_it(monkeypatch):
    clock = FakeClock()
    clock.now = 100.0
    monkeypatch.setattr(budget, "_command_start", None)
    budget.mark_command_start(70.0)  # train.py, at import: 30 s before the callbacks are built
    first = TimeBudget(total=100, clock=clock)
    second = TimeBudget(total=100, clock=clock)  # a later multirun job: its own start
    assert first.elapsed() == pytest.approx(30.0) and second.elapsed() == pytest.approx(0.0)


def test_without_a_mark_a_budget_counts_from_when_it_is_built(monkeypatch):
    monkeypatch.setattr(budget, "_command_start", None)  # train() called from a notebook, not train.py
    clock = FakeClock()
    clock.now = 5000.0
    assert TimeBudget(total=100, clock=clock).elapsed() == 0.0


def test_importing_train_py_marks_the_commands_start(monkeypatch):
    monkeypatch.setattr(budget, "_command_start", None)
    spec = importlib.util.spec_from_file_location("train_entry", REPO / "train.py")
    entry = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(entry)
    assert budget._command_start == entry.STARTED


def test_durations_read_as_lightnings_max_time_hh_mm_ss_or_seconds():
    assert parse_duration("00:00:20:00") == 1200.0
    assert parse_duration("00:02:30:00") == 9000.0
    assert parse_duration("01:00:00:05") == 86405.0
    assert parse_duration("02:00:00") == 7200.0  # HH:MM:SS, as a user writes two hours
    assert parse_duration(90) == 90.0


@pytest.mark.parametrize("bad", ["20:00", "1:00:00:00:00", "00:00:xx:00", 0, -5, None, "00:00:00:00", "00:00:00"])
def test_a_bad_total_is_refused_naming_the_argument(bad):
    with pytest.raises(ValueError, match="callbacks.time_budget.total"):
        TimeBudget(total=bad)


def test_a_bad_margin_or_clock_start_is_refused_naming_the_argument():
    with pytest.raises(ValueError, match="callbacks.time_budget.margin_s"):
        TimeBudget(total=60, margin_s=60)
    with pytest.raises(ValueError, match="callbacks.time_budget.since"):
        TimeBudget(total=60, since="epoch")


def test_the_learning_rate_falls_once_when_the_budgets_fraction_has_passed(tmp_path, caplog):
    # total 200, at 0.5: batches start at t = 53, 63, ..., 103; the sixth (step 5 done) is the first after 100 s
    decay = BudgetDecay(at=0.5, gamma=0.1)
    with caplog.at_level(logging.INFO, logger="roadsfm.budget"):
        model, trainer, clock, timer = fit(tmp_path, total=200, callbacks=[decay])
    assert trainer.global_step == 11  # the budget stops where it did without the decay
    assert model.lrs == pytest.approx([0.01] * 5 + [0.001] * 6)
    assert decay.decayed_at_step == 5
    trainer.save_checkpoint(tmp_path / "after.ckpt")  # what a resumed run's BudgetDecay is loaded from
    assert torch.load(tmp_path / "after.ckpt", weights_only=False)["callbacks"]["BudgetDecay"] == {"decayed_at_step": 5}
    assert any("learning rate x0.1 from step 5: 103 s of the 200 s budget passed" in r.getMessage()
               for r in caplog.records)


def test_a_run_resumed_after_the_decay_does_not_decay_again(tmp_path):
    decay = BudgetDecay(at=0.1, gamma=0.1)
    decay.load_state_dict({"decayed_at_step": 5})  # what a checkpoint written after the decay holds
    model, _, _, _ = fit(tmp_path, total=200, callbacks=[decay])
    assert model.lrs == pytest.approx([0.01] * 11)  # the checkpoint's optimizer carries the decayed rate itself


def test_the_decay_composes_with_an_epoch_scheduler(tmp_path):
    class Stepped(TimedModel):
        def configure_optimizers(self):
            optimizer = torch.optim.SGD(self.parameters(), lr=0.01)
            return {"optimizer": optimizer, "lr_scheduler": torch.optim.lr_scheduler.StepLR(optimizer, 1, gamma=0.5)}

    model, _, _, _ = fit(tmp_path, total=200, callbacks=[BudgetDecay(at=0.5, gamma=0.1)], model_class=Stepped)
    # epoch 0: five steps at 0.01, the sixth decayed; epoch 1: StepLR halves the decayed rate
    assert model.lrs == pytest.approx([0.01] * 5 + [0.001] + [0.0005] * 5)


def test_the_decay_without_a_budget_is_refused_naming_both_callbacks(tmp_path):
    with pytest.raises(ValueError, match=r"callbacks.budget_decay .* callbacks.time_budget"):
        fit(tmp_path, total=None, callbacks=[BudgetDecay()], max_epochs=1)


@pytest.mark.parametrize("at, gamma, name", [(0, 0.1, "at"), (1.0, 0.1, "at"), (True, 0.1, "at"), ("0.9", 0.1, "at"),
                                             (0.9, 0, "gamma"), (0.9, 1.0, "gamma"), (0.9, -0.1, "gamma")])
def test_a_bad_decay_is_refused_naming_the_argument(at, gamma, name):
    with pytest.raises(ValueError, match=f"callbacks.budget_decay.{name}"):
        BudgetDecay(at=at, gamma=gamma)
