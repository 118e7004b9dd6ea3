"""Shared test fixtures: offline wandb, two CPU threads (ROADSFM_TEST_THREADS to change), one tiny synthetic world per session."""

import os

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("HYDRA_FULL_ERROR", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

# 1 beside a CPU-heavy job: two threads of a niced process wait on each other at every parallel region
torch.set_num_threads(int(os.environ.get("ROADSFM_TEST_THREADS", "2")))

from pathlib import Path  # noqa: E402


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread for a module (`pytestmark = pytest.mark.usefixtures("one_thread")`): tiny networks
    run no faster on two, and far slower on a shared, busy machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """The `tiny` synthetic world (160x64, a few short sequences), generated once per test session."""
    from roadsfm.data.synthetic import generate_world, preset

    return generate_world(tmp_path_factory.mktemp("worlds") / "tiny", preset("tiny"), progress=False)


@pytest.fixture(scope="session")
def trained_checkpoint(tiny_world, tmp_path_factory) -> Path:
    """A checkpoint of two training steps on the tiny world at 160x64, written by the real training job
    (shared by the evaluation, prediction and export tests)."""
    from train_helpers import compose_config, tiny_overrides

    from roadsfm.training import train

    out = tmp_path_factory.mktemp("train_run")
    train(compose_config("train", tiny_overrides(tiny_world) + ["+trainer.max_steps=2"], out))
    return out / "checkpoints" / "last.ckpt"
