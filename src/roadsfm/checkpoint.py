"""Checkpoints that are never half-written, a last.ckpt that survives a kill, and clear errors for a
checkpoint that is missing, broken or of another model."""

from __future__ import annotations

import logging
import os
import signal
import threading
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.environments import SLURMEnvironment
from lightning.pytorch import Callback
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities.exceptions import SIGTERMException
from lightning.pytorch.utilities.rank_zero import rank_zero_info

from roadsfm.atomic import atomic_path

log = logging.getLogger(__name__)


class AtomicCheckpointIO(TorchCheckpointIO):
    """torch.save into a temporary file beside the target, then os.replace: a crash leaves the old file intact.

    A failed write (a full disk) raises an OSError naming the checkpoint; the previous file stays as it was.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options=None) -> None:
        if "://" in str(path):  # remote filesystems: fsspec's own writer
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(path)
        _remove_stale_temporaries(path)
        try:
            with atomic_path(path) as tmp, open(tmp, "wb") as f:
                torch.save(checkpoint, f)
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            kept = f"the previous {path.name} is intact" if path.is_file() else f"no {path.name} was written"
            raise OSError(exc.errno, f"could not write checkpoint {path} ({exc.strerror or exc}); {kept}") from exc


def _remove_stale_temporaries(path: Path) -> None:
    """Delete half-written temporaries of `path` that a killed process left behind (atomic_path's names)."""
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)
        log.info("removed %s, left by a write that was killed", stale)


class LastCheckpoint(Callback):
    """checkpoints/last.ckpt, the state a killed or pre-empted run resumes from (`ckpt_path=...`).

    Rewritten every `every_n_train_steps` optimizer steps, after each validation and at the end of training.
    SIGTERM (Lightning's handler) and SIGUSR1 (outside SLURM's auto-requeue, which Lightning handles itself)
    write it at the next step boundary and stop training; roadsfm.training.train then returns normally.
    """

    def __init__(self, dirpath: str | os.PathLike, every_n_train_steps: int, filename: str = "last.ckpt") -> None:
        if not (isinstance(every_n_train_steps, int) and every_n_train_steps >= 1):
            raise ValueError(
                f"callbacks.last_checkpoint.every_n_train_steps must be an integer >= 1, got {every_n_train_steps!r}"
            )
        self.path = Path(dirpath) / filename
        self.every_n_train_steps = every_n_train_steps
        self._saved_step: int | None = None
        self._stop_signal: int | None = None
        self._usr1_installed = False

    # ------------------------------------------------------------------ signals
    def on_train_start(self, trainer, pl_module) -> None:
        self._saved_step = trainer.global_step  # nothing to save before a step has been taken (or resumed)
        in_main_thread = threading.current_thread() is threading.main_thread()  # where Python allows handlers
        if in_main_thread and hasattr(signal, "SIGUSR1") and not _slurm_requeues(trainer):
            self._previous_usr1 = signal.signal(signal.SIGUSR1, self._on_sigusr1)
            self._usr1_installed = True

    def _on_sigusr1(self, signum, frame) -> None:
        # SIGUSR1 (a batch system's warning before pre-emption) takes SIGTERM's path: one way to stop
        self._stop_signal = signum
        signal.raise_signal(signal.SIGTERM)

    def teardown(self, trainer, pl_module, stage: str) -> None:
        if self._usr1_installed:
            signal.signal(signal.SIGUSR1, self._previous_usr1)
            self._usr1_installed = False

    def stop_requested(self, trainer) -> bool:
        return bool(trainer.received_sigterm) or self._stop_signal is not None

    # ------------------------------------------------------------------ saving
    def save(self, trainer, reason: str) -> None:
        if trainer.fast_dev_run or trainer.sanity_checking or self._saved_step == trainer.global_step:
            return
        trainer.save_checkpoint(self.path)
        self._saved_step = trainer.global_step
        log.debug("wrote %s at step %d (%s)", self.path, trainer.global_step, reason)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.stop_requested(trainer):
            self.save(trainer, "stop signal")
            rank_zero_info(
                f"stop signal at step {trainer.global_step}: wrote {self.path}; resume with ckpt_path={self.path}"
            )
            raise SIGTERMException()  # Lightning's own way out of the loops (on_exception hooks, loggers closed)
        if trainer.global_step % self.every_n_train_steps == 0:
            self.save(trainer, f"every {self.every_n_train_steps} steps")

    def on_validation_end(self, trainer, pl_module) -> None:
        if trainer.state.fn == "fit":
            self.save(trainer, "validation")

    def on_train_end(self, trainer, pl_module) -> None:
        self.save(trainer, "end of training")  # max_steps or max_time may end training between the triggers

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        # a signal during validation or data loading stops Lightning's loops before a step boundary
        if self.stop_requested(trainer):
            self.save(trainer, "stop signal")


def _slurm_requeues(trainer) -> bool:
    """True where Lightning's SLURM auto-requeue owns SIGUSR1 (hpc checkpoint + scontrol requeue)."""
    environment = getattr(trainer.strategy, "cluster_environment", None)
    if environment is None:
        return SLURMEnvironment.detect()
    return isinstance(environment, SLURMEnvironment) and environment.auto_requeue


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint on the CPU with a clear error when the file is missing or not a checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(
            f"checkpoint {path} is truncated or corrupt ({path.stat().st_size} bytes; torch.load: "
            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}). Resume from an intact one, such as an "
            "earlier run's checkpoints/last.ckpt"
        ) from exc
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise ValueError(f"{path} is not a Lightning checkpoint of this project (no 'state_dict')")
    return checkpoint


def check_compatible(model: torch.nn.Module, checkpoint: dict[str, Any], path: str | os.PathLike) -> None:
    """Raise a ValueError naming the checkpoint and the mismatching weights if they do not fit `model`."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    found = {k: tuple(v.shape) for k, v in checkpoint["state_dict"].items()}
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    wrong = sorted(k for k in set(expected) & set(found) if expected[k] != found[k])
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})")
        if wrong:
            parts.append(f"{len(wrong)} with other shapes (e.g. {wrong[0]}: checkpoint {found[wrong[0]]}, model {expected[wrong[0]]})")
        raise ValueError(
            f"checkpoint {path} does not match the configured model: " + "; ".join(parts)
            + ". Use the model config the checkpoint was trained with (e.g. experiment=monodepth2 for the ablation)."
        )
