"""Per-network learning rates: `optim.lr_scale` maps a module prefix to a factor on the optimizer's lr.

    python train.py optim.lr_scale.pose_net=3                 # the Pose-CNN at 3x the lr, the rest at 1x
    python train.py +optim.lr_scale.pose_net.encoder=3        # a key conf/optim does not list needs the +

A key names a submodule of the LightningModule by its dotted path (`pose_net`, `pose_net.encoder`,
`depth_net.decoder`); each parameter takes the factor of the longest key its name falls under, and 1
where none does. The factors apply to the lr the optimizer starts with, so a scheduler's or
`callbacks.budget_decay`'s decay keeps their ratios. conf/optim lists the three networks at 1, which is the
same as no factors at all: one parameter group, the paper's single learning rate.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

import torch
from torch import nn


def check_lr_scale(lr_scale: Mapping[str, float] | None) -> dict[str, float]:
    """{prefix: factor} as plain types, every factor a finite number > 0, factors of 1 left out (they change
    nothing); None or {} for none."""
    if lr_scale is None:
        return {}
    if not isinstance(lr_scale, Mapping):
        raise ValueError(f"optim.lr_scale must map module names to factors, got {lr_scale!r}")
    checked = {}
    for key, factor in lr_scale.items():
        if not isinstance(key, str) or not key or key.startswith(".") or key.endswith("."):
            raise ValueError(f"optim.lr_scale: {key!r} is not a module name such as pose_net or pose_net.encoder")
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not math.isfinite(factor) or factor <= 0:
            raise ValueError(f"optim.lr_scale.{key} must be a number > 0, got {factor!r}")
        if factor != 1:
            checked[key] = float(factor)
    return checked


def _owner(name: str, keys: list[str]) -> str | None:
    """The longest key that `name` (a parameter's dotted name) falls under, or None."""
    matches = [key for key in keys if name == key or name.startswith(key + ".")]
    return max(matches, key=len) if matches else None


def parameter_groups(module: nn.Module, lr_scale: Mapping[str, float]) -> list[dict] | Iterator[nn.Parameter]:
    """The `params` argument for the optimizer: all parameters in one group when lr_scale is empty,
    else one group per factor, each carrying `lr_scale` (applied by `apply_lr_scale`) and the keys it
    covers as `name`. A key that matches no parameter is refused: a typo would otherwise train at 1x."""
    if not lr_scale:
        return module.parameters()
    keys = list(lr_scale)
    named = list(module.named_parameters())
    unused = [key for key in keys if not any(_owner(name, [key]) for name, _ in named)]
    if unused:
        tops = sorted({name.split(".")[0] for name, _ in named})
        raise ValueError(f"optim.lr_scale: no parameters under {', '.join(unused)} (the networks are {', '.join(tops)})")
    groups: dict[float, dict] = {}
    for name, parameter in named:
        owner = _owner(name, keys)
        factor = 1.0 if owner is None else lr_scale[owner]
        group = groups.setdefault(factor, {"params": [], "lr_scale": factor, "name": []})
        group["params"].append(parameter)
        if owner is not None and owner not in group["name"]:
            group["name"].append(owner)
    for group in groups.values():
        group["name"] = ", ".join(group["name"]) or "rest"
    return list(groups.values())


def apply_lr_scale(optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
    """Multiply each group's starting lr by its `lr_scale` (once, before a scheduler records initial_lr)."""
    for group in optimizer.param_groups:
        factor = group.get("lr_scale", 1.0)
        if factor != 1.0:
            group["lr"] = group["lr"] * factor
    return optimizer


def group_factors(params) -> list[float]:
    """The sorted factors of what `parameter_groups` returned, or of a saved optimizer state's param_groups."""
    if not isinstance(params, list):
        return [1.0]
    return sorted(float(group.get("lr_scale", 1.0)) for group in params)


def check_resumed_groups(checkpoint: Mapping, module: nn.Module, lr_scale: Mapping[str, float], path: str) -> None:
    """Refuse to resume a run whose checkpoint was trained with other factors: its optimizer state holds one group
    per factor, and torch would fail on the count, or, with the same count, go on with the checkpoint's lrs."""
    states = checkpoint.get("optimizer_states") or []
    if not states:
        return
    saved = group_factors(states[0].get("param_groups", []))
    wanted = group_factors(parameter_groups(module, lr_scale))
    if saved != wanted:
        raise ValueError(
            f"{path} was trained with the lr factors {saved} (optim.lr_scale), this run asks for {wanted} "
            f"({dict(lr_scale) or 'none'}): resume it with the optim.lr_scale it was trained with, or start a new run"
        )
