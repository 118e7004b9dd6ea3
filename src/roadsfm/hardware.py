"""What this machine runs fast: whether the CPU has native bf16 arithmetic, and the memory layout to use.

bf16 autocast pays on a CPU only with native bf16 matrix instructions (Intel AMX or AVX512_BF16).
Without them the quickstart's step was slower in bf16 than in float32 on both such machines measured
(BENCHMARKS.md, issue 10): 44 s against 4.8 s on an AVX2-only AMD EPYC, where oneDNN has no bf16
kernels and PyTorch falls back to reference loops, and 10.5 s against 5.0 s on an AVX-512 Xeon
without AVX512_BF16, where oneDNN emulates bf16 (`torch.ops.mkldnn._is_mkldnn_bf16_supported()` is
True there, so it cannot be the test). So the CPU quickstart asks `cpu_precision()` instead of
naming bf16.

The channels-last layout is oneDNN's fast path for bf16 on AMX and cuDNN's on tensor cores. In float32
it depends on the vector width: on the AVX2 EPYC the plain NCHW layout was x1.15 faster a step, on the
AVX-512 Xeon channels-last was x1.14-1.17 faster (A/B in one session, BENCHMARKS.md, issue 10).
`channels_last: auto` (the model's default) follows `prefer_channels_last`.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

# /proc/cpuinfo flags of native bf16 matrix / dot-product instructions
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
CPUINFO = Path("/proc/cpuinfo")
CHANNELS_LAST_SETTINGS = (True, False, "auto")


def cpu_flags(cpuinfo: str | Path = CPUINFO) -> set[str] | None:
    """The first processor's feature flags from a Linux cpuinfo file; None where there is none (macOS, Windows)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return set(value.split())
    return None


@functools.cache
def cpu_has_native_bf16(cpuinfo: str | Path = CPUINFO) -> bool:
    """True if the CPU has native bf16 matrix instructions (AMX or AVX512_BF16).

    Without a cpuinfo file it asks oneDNN whether it has bf16 kernels for this CPU.
    """
    flags = cpu_flags(cpuinfo)
    if flags is None:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return any(flag in flags for flag in NATIVE_BF16_FLAGS)


@functools.cache
def cpu_has_avx512(cpuinfo: str | Path = CPUINFO) -> bool:
    """True if the CPU has AVX-512 (avx512f); without a cpuinfo file, ATen's dispatch level says."""
    flags = cpu_flags(cpuinfo)
    if flags is None:
        return torch.backends.cpu.get_cpu_capability() == "AVX512"
    return "avx512f" in flags


def cpu_precision() -> str:
    """Lightning's precision for CPU training here: `bf16-mixed` with native bf16, else `32-true`.

    The `${roadsfm.cpu_precision:}` resolver of conf/experiment/quickstart.yaml.
    """
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


def prefer_channels_last(device_type: str, bf16: bool) -> bool:
    """Channels-last on GPUs, on CPUs with AVX-512, and for bf16 with native bf16; NCHW otherwise
    (float32 on an AVX2 CPU)."""
    if device_type == "cuda":
        return True
    return cpu_has_avx512() or (bool(bf16) and cpu_has_native_bf16())


def check_channels_last(setting) -> bool | str:
    """`setting` as given if it is true, false or "auto"; a ValueError naming model.channels_last otherwise."""
    if isinstance(setting, bool) or setting == "auto":
        return setting
    raise ValueError(f"model.channels_last must be true, false or auto, got {setting!r}")


def resolve_channels_last(setting, device_type: str, bf16: bool) -> bool:
    """The layout to run: an explicit true/false as given, `auto` by `prefer_channels_last`."""
    setting = check_channels_last(setting)
    return prefer_channels_last(device_type, bf16) if setting == "auto" else setting
