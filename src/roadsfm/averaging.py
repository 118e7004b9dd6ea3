"""An exponential moving average of the weights (callbacks.weight_averaging), with a window that grows with
the run, so that a run bounded by time (the quickstart's 20 minutes, `experiment=long`'s 2.5 hours) averages
over about the same fraction of its steps whatever the machine's speed.

After n updates the average moves towards the current weights by 1 - decay_n, with

    decay_n = min(max_decay, (1 + n) / (warmup + n)),

the schedule of TensorFlow's ExponentialMovingAverage with num_updates (warmup 10): a window of about
(warmup + n) / (warmup - 1) steps, n / 9 for warmup 10, until it reaches 1 / (1 - max_decay) steps. The
first update copies the weights (torch.optim.swa_utils.AveragedModel), so the random initial weights never
enter the average. Buffers (BatchNorm statistics) are averaged with the weights; integer ones
(num_batches_tracked) follow the current model.

Lightning's WeightAveraging does the rest: validation runs on the average, checkpoints hold the average
as their `state_dict` (what evaluate.py, predict.py and export.py load) and the current weights as
`current_model_state`, and a resumed run continues both.

No experiment turns it on (`+callbacks.weight_averaging._target_=roadsfm.averaging.WeightEMA` does): at the
quickstart's ~300 float32 steps it improved depth but shortened the Pose-CNN's still-growing steps, and the
road homography lost to ORB on more held-out worlds (BENCHMARKS.md, issue 9 C, "Weight averaging").
"""

from __future__ import annotations

from typing import Any

import torch
from lightning.pytorch.callbacks import WeightAveraging


def ema_decay(num_averaged: int, warmup: float, max_decay: float) -> float:
    """decay_n above, for an average of `num_averaged` >= 1 earlier updates."""
    return min(max_decay, (1.0 + num_averaged) / (warmup + num_averaged))


class WeightEMA(WeightAveraging):
    """Lightning's WeightAveraging with the growing-window EMA of this module's docstring.

    warmup: > 1; the window is about n / (warmup - 1) steps after n updates.
    max_decay: in (0, 1); the longest window, 1 / (1 - max_decay) steps.
    """

    def __init__(self, warmup: float = 10.0, max_decay: float = 0.999, device=None, use_buffers: bool = True) -> None:
        if isinstance(warmup, bool) or not isinstance(warmup, (int, float)) or not warmup > 1:
            raise ValueError(f"callbacks.weight_averaging.warmup must be a number > 1, got {warmup!r}")
        if isinstance(max_decay, bool) or not isinstance(max_decay, (int, float)) or not 0 < max_decay < 1:
            raise ValueError(f"callbacks.weight_averaging.max_decay must be in (0, 1), got {max_decay!r}")
        self.warmup, self.max_decay = float(warmup), float(max_decay)
        super().__init__(device=device, use_buffers=use_buffers, multi_avg_fn=self._update)
        self._trained_state: dict[str, torch.Tensor] | None = None

    def on_train_start(self, trainer, pl_module) -> None:
        self._trained_state = None

    def on_train_end(self, trainer, pl_module) -> None:
        # Lightning leaves the average in the model after training; a checkpoint written after that (this
        # project's last.ckpt may be) must still carry the weights that training goes on from when resumed
        self._trained_state = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}
        super().on_train_end(trainer, pl_module)

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        super().on_save_checkpoint(trainer, pl_module, checkpoint)
        if self._trained_state is not None and "current_model_state" in checkpoint:
            checkpoint["current_model_state"] = self._trained_state

    @torch.no_grad()
    def _update(self, averaged: list[torch.Tensor], current: list[torch.Tensor], num_averaged: torch.Tensor) -> None:
        """AveragedModel's multi_avg_fn: one group of same-device, same-dtype tensors, updated in place."""
        if not (averaged[0].is_floating_point() or averaged[0].is_complex()):
            torch._foreach_copy_(averaged, current)  # step counters: an average of integers means nothing
            return
        decay = ema_decay(int(num_averaged), self.warmup, self.max_decay)
        torch._foreach_lerp_(averaged, current, 1.0 - decay)
