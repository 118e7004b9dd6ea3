"""callbacks.weight_averaging (roadsfm.averaging.WeightEMA): the average it keeps, what checkpoints hold, resuming."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from lightning.pytorch import Callback

from roadsfm.averaging import WeightEMA, ema_decay


class Tiny(L.LightningModule):
    """A linear layer and a BatchNorm (a float buffer and an integer one), SGD on fixed batches."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.layer = torch.nn.Linear(3, 2)
        self.norm = torch.nn.BatchNorm1d(2)
        self.seen_in_validation: dict[str, torch.Tensor] | None = None

    def training_step(self, batch, batch_idx):
        return self.norm(self.layer(batch[0])).sub(batch[1]).pow(2).mean()

    def validation_step(self, batch, batch_idx):
        self.seen_in_validation = {k: v.clone() for k, v in self.state_dict().items()}

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.5)


def batches(n: int = 4) -> torch.utils.data.DataLoader:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(n * 4, 3, generator=g)
    data = torch.utils.data.TensorDataset(x, x[:, :2] * 2.0 + 1.0)
    return torch.utils.data.DataLoader(data, batch_size=4, shuffle=False)


class Trajectory(Callback):
    """The model's state after every optimizer step."""

    def __init__(self) -> None:
        self.states: list[dict[str, torch.Tensor]] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.states.append({k: v.detach().clone() for k, v in pl_module.state_dict().items()})


def continued_average(average, states, first_n: int, warmup: float, max_decay: float) -> dict[str, torch.Tensor]:
    """`average` of `first_n` earlier updates, updated by hand with each of `states` in turn."""
    average = {k: v.clone() for k, v in average.items()}
    for n, state in enumerate(states, start=first_n):
        decay = ema_decay(n, warmup, max_decay)
        for k, v in state.items():
            average[k] = decay * average[k] + (1 - decay) * v if v.is_floating_point() else v.clone()
    return average


def expected_average(states, warmup: float, max_decay: float) -> dict[str, torch.Tensor]:
    """The average of a whole trajectory: its first state copied, then one update per later state."""
    return continued_average(states[0], states[1:], 1, warmup, max_decay)


def fit(tmp_path, max_steps: int, ema: WeightEMA, ckpt_path=None, val_dataloaders=None, **trainer_kwargs):
    model, trajectory = Tiny(), Trajectory()
    trainer = L.Trainer(max_steps=max_steps, max_epochs=-1, callbacks=[trajectory, ema], logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=tmp_path, **trainer_kwargs)
    trainer.fit(model, train_dataloaders=batches(), val_dataloaders=val_dataloaders, ckpt_path=ckpt_path)
    return model, trainer, trajectory


def assert_states_equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-6, atol=1e-7, msg=k)


def test_the_decay_grows_with_the_updates_up_to_its_cap():
    assert ema_decay(1, 10, 0.999) == pytest.approx(2 / 11)
    assert ema_decay(90, 10, 0.999) == pytest.approx(0.91)
    assert ema_decay(100_000, 10, 0.99) == 0.99  # capped: a window of 100 steps


def test_the_checkpoint_holds_the_average_and_the_trained_weights(tmp_path):
    model, trainer, trajectory = fit(tmp_path, max_steps=9, ema=WeightEMA(warmup=4, max_decay=0.6))
    average = expected_average(trajectory.states, warmup=4, max_decay=0.6)
    trained = trajectory.states[-1]
    assert not torch.allclose(average["layer.weight"], trained["layer.weight"])  # the test can tell them apart
    assert average["norm.num_batches_tracked"] == 9  # integer buffers follow the model
    assert_states_equal(model.state_dict(), average)  # after fit the model is the average (Lightning's way)
    trainer.save_checkpoint(tmp_path / "end.ckpt")  # written after training ended, as last.ckpt may be
    checkpoint = torch.load(tmp_path / "end.ckpt", weights_only=False)
    assert_states_equal(checkpoint["state_dict"], average)  # what evaluate.py / predict.py load
    assert_states_equal(checkpoint["current_model_state"], trained)  # what a resumed run trains on from


def test_validation_runs_on_the_average(tmp_path):
    val = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.zeros(4, 3)), batch_size=4)
    model, _, trajectory = fit(tmp_path, max_steps=8, ema=WeightEMA(warmup=4), val_dataloaders=val,
                               num_sanity_val_steps=0)  # validations after steps 4 and 8
    assert len(trajectory.states) == 8
    assert_states_equal(model.seen_in_validation, expected_average(trajectory.states, 4, 0.999))


def test_a_resumed_run_continues_both_the_weights_and_the_average(tmp_path):
    _, _, straight = fit(tmp_path / "a", max_steps=8, ema=WeightEMA(warmup=4, max_decay=0.7))
    _, first, _ = fit(tmp_path / "b", max_steps=4, ema=WeightEMA(warmup=4, max_decay=0.7))
    first.save_checkpoint(tmp_path / "half.ckpt")  # after training ended: the model holds the average by then
    half = torch.load(tmp_path / "half.ckpt", weights_only=False)
    resumed, _, trajectory = fit(tmp_path / "c", max_steps=8, ema=WeightEMA(warmup=4, max_decay=0.7),
                                 ckpt_path=tmp_path / "half.ckpt")
    assert len(trajectory.states) == 4  # steps 5-8 only
    # training went on from the trained weights, not from the average: step 5 is the uninterrupted run's
    # (later steps see other batches: Lightning's resume does not restore a plain loader's position)
    assert_states_equal(trajectory.states[0], straight.states[4])
    average = continued_average(half["state_dict"], trajectory.states, 4, 4, 0.7)  # from the average's own count
    assert_states_equal(resumed.state_dict(), average)


@pytest.mark.parametrize("warmup, max_decay, name", [(1, 0.99, "warmup"), (True, 0.99, "warmup"), ("10", 0.99, "warmup"),
                                                     (10, 1.0, "max_decay"), (10, 0, "max_decay")])
def test_bad_settings_are_refused_naming_the_argument(warmup, max_decay, name):
    with pytest.raises(ValueError, match=f"callbacks.weight_averaging.{name}"):
        WeightEMA(warmup=warmup, max_decay=max_decay)
