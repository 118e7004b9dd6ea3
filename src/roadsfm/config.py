"""Hydra/OmegaConf helpers shared by train.py and evaluate.py: resolvers and config checks."""

from __future__ import annotations

import netrc
import os
from pathlib import Path

from omegaconf import OmegaConf

from roadsfm.hardware import cpu_precision


def wandb_offline() -> bool:
    """True unless the user is logged in to wandb (WANDB_API_KEY set or an api.wandb.ai entry in ~/.netrc).

    WANDB_MODE=online/offline, when set, decides.
    """
    mode = os.environ.get("WANDB_MODE", "").lower()
    if mode in ("online", "run"):
        return False
    if mode in ("offline", "dryrun", "disabled"):
        return True
    if os.environ.get("WANDB_API_KEY"):
        return False
    try:
        rc = netrc.netrc(os.environ.get("NETRC", str(Path.home() / ".netrc")))
        return rc.authenticators("api.wandb.ai") is None
    except (FileNotFoundError, netrc.NetrcParseError, OSError):
        return True


def launch_dir() -> str:
    """The directory the command was started in (train.py never changes it: hydra.job.chdir is false).

    It stands in for `${hydra:runtime.cwd}` in conf/paths, because Hydra's sweeper resolves
    hydra.sweep.dir (under paths.log_dir) before any job runs, when the `hydra:` resolver has no
    config yet: `python train.py -m ...` would fail with "HydraConfig was not set".
    """
    return os.getcwd()


def positive(value) -> bool:
    """True where a config number is above 0 (`${roadsfm.positive:${loss.vertical}}`: a term's weight
    decides whether the data it needs is produced)."""
    return float(value) > 0


def register_resolvers() -> None:
    """Register the project's OmegaConf resolvers once (safe to call repeatedly)."""
    if not OmegaConf.has_resolver("roadsfm.wandb_offline"):
        OmegaConf.register_new_resolver("roadsfm.wandb_offline", wandb_offline)
    if not OmegaConf.has_resolver("roadsfm.launch_dir"):
        OmegaConf.register_new_resolver("roadsfm.launch_dir", launch_dir)
    if not OmegaConf.has_resolver("roadsfm.cpu_precision"):
        OmegaConf.register_new_resolver("roadsfm.cpu_precision", cpu_precision)
    if not OmegaConf.has_resolver("roadsfm.positive"):
        OmegaConf.register_new_resolver("roadsfm.positive", positive)


CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")
