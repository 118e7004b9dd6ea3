"""roadsfm.hardware: bf16 only where the CPU has it natively, and the memory layout that suits the precision."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from train_helpers import compose_config

from roadsfm import hardware
from roadsfm.bench import parse_precisions
from roadsfm.inference import ModelSpec, Predictor
from roadsfm.models import DepthNet, GroundNet, PoseNet
from roadsfm.module import RoadSfMModule

AMX_CPUINFO = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n\nprocessor\t: 1\n"
AVX2_CPUINFO = "processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 avx2 fma\n"
ARM_CPUINFO = "processor\t: 0\nFeatures\t: fp asimd bf16 i8mm\n"


def _cpu(monkeypatch, native: bool, avx512: bool) -> None:
    """The layout tests' CPU: with or without native bf16 and AVX-512, whatever this machine has."""
    monkeypatch.setattr(hardware, "cpu_has_native_bf16", lambda *a: native)
    monkeypatch.setattr(hardware, "cpu_has_avx512", lambda *a: avx512)


@pytest.mark.parametrize("text, native", [(AMX_CPUINFO, True), (AVX2_CPUINFO, False), (ARM_CPUINFO, False)])
def test_native_bf16_is_read_from_the_cpus_flags(tmp_path, text, native):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(text)
    assert hardware.cpu_has_native_bf16(cpuinfo) is native


def test_avx512_without_bf16_is_not_native(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("flags\t: avx2 avx512f avx512bw avx512_vnni\n")
    assert hardware.cpu_flags(cpuinfo) == {"avx2", "avx512f", "avx512bw", "avx512_vnni"}
    assert not hardware.cpu_has_native_bf16(cpuinfo)


def test_without_a_cpuinfo_file_onednn_is_asked(tmp_path, monkeypatch):
    asked = []
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: asked.append(1) or True, raising=False)
    assert hardware.cpu_flags(tmp_path / "absent") is None
    assert hardware.cpu_has_native_bf16(tmp_path / "absent") is True
    assert asked == [1]


@pytest.mark.parametrize("native, precision", [(True, "bf16-mixed"), (False, "32-true")])
def test_the_cpu_precision_is_bf16_only_with_native_bf16(monkeypatch, native, precision):
    monkeypatch.setattr(hardware, "cpu_has_native_bf16", lambda *a: native)
    assert hardware.cpu_precision() == precision


@pytest.mark.parametrize("native", [True, False])
def test_the_quickstart_trains_in_the_cpus_precision(tmp_path, monkeypatch, native):
    monkeypatch.setattr(hardware, "cpu_has_native_bf16", lambda *a: native)
    cfg = compose_config("train", ["experiment=quickstart"], tmp_path)
    assert cfg.trainer.precision == ("bf16-mixed" if native else "32-true")
    assert cfg.model.channels_last == "auto"


@pytest.mark.parametrize(
    "device, bf16, native, expected",
    [("cuda", False, False, True), ("cuda", True, False, True), ("cpu", False, True, False),
     ("cpu", True, True, True), ("cpu", True, False, False)],
)
def test_channels_last_on_gpus_and_for_native_bf16_only_without_avx512(monkeypatch, device, bf16, native, expected):
    _cpu(monkeypatch, native=native, avx512=False)
    assert hardware.prefer_channels_last(device, bf16) is expected
    assert hardware.resolve_channels_last("auto", device, bf16) is expected
    assert hardware.resolve_channels_last(not expected, device, bf16) is (not expected)  # an explicit setting stands


@pytest.mark.parametrize("text, avx512", [(AMX_CPUINFO, True), (AVX2_CPUINFO, False), (ARM_CPUINFO, False)])
def test_avx512_is_read_from_the_cpus_flags(tmp_path, text, avx512):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(text)
    assert hardware.cpu_has_avx512(cpuinfo) is avx512


@pytest.mark.parametrize("bf16", [False, True])
def test_float32_runs_channels_last_on_an_avx512_cpu_without_native_bf16(monkeypatch, bf16):
    """The AVX-512 Xeon without bf16 ran a float32 step x1.14-1.17 faster channels-last; the AVX2 EPYC x1.15 slower."""
    _cpu(monkeypatch, native=False, avx512=True)
    assert hardware.prefer_channels_last("cpu", bf16) is True
    model = _module("auto")
    model._trainer = SimpleNamespace(precision="32-true", strategy=SimpleNamespace(root_device=torch.device("cpu")))
    model.setup("fit")
    assert model.channels_last is True and _layouts(model) == {True}


def test_a_wrong_layout_setting_names_the_option():
    with pytest.raises(ValueError, match="model.channels_last must be true, false or auto, got 'yes'"):
        hardware.check_channels_last("yes")
    with pytest.raises(ValueError, match="model.channels_last"):
        RoadSfMModule(DepthNet(num_layers=18), PoseNet(num_layers=18), None, loss={"xi": 0, "road_depth": 0,
                      "scale_mode": "none"}, channels_last="yes")


def _layouts(module: torch.nn.Module) -> set[bool]:
    """For every 4-D weight with several input channels and a kernel wider than 1: is it channels-last?"""
    return {p.is_contiguous(memory_format=torch.channels_last)
            for p in module.parameters() if p.dim() == 4 and p.shape[1] > 1 and p.shape[-1] > 1}


SPEC = ModelSpec(height=64, width=160, camera_height=1.65, frame_ids=(0, -1, 1), normal_prior=(0.0, -1.0, 0.0))


def _module(channels_last) -> RoadSfMModule:
    torch.manual_seed(0)
    return RoadSfMModule(DepthNet(num_layers=18), PoseNet(num_layers=18), GroundNet(num_layers=18),
                         channels_last=channels_last)


@pytest.mark.parametrize("precision, native, expected", [("32-true", True, False), ("bf16-mixed", True, True),
                                                         ("bf16-mixed", False, False)])
def test_auto_layout_is_chosen_when_training_sets_up(monkeypatch, precision, native, expected):
    _cpu(monkeypatch, native=native, avx512=False)
    model = _module("auto")
    assert _layouts(model) == {False} and model.channels_last is False  # NCHW until the Trainer's setup
    model._trainer = SimpleNamespace(precision=precision, strategy=SimpleNamespace(root_device=torch.device("cpu")))
    model.setup("fit")
    assert model.channels_last is expected
    assert _layouts(model) == {expected}
    assert model._layout(torch.rand(1, 3, 8, 16)).is_contiguous(memory_format=torch.channels_last) is expected


def test_an_explicit_layout_is_kept_by_setup(monkeypatch):
    _cpu(monkeypatch, native=False, avx512=False)
    model = _module(True)
    assert _layouts(model) == {True}
    model._trainer = SimpleNamespace(precision="32-true", strategy=SimpleNamespace(root_device=torch.device("cpu")))
    model.setup("fit")
    assert _layouts(model) == {True}


@pytest.mark.parametrize("trained_in", [True, False])
@pytest.mark.parametrize("precision, native, expected", [("32", True, False), ("bf16", True, True), ("bf16", False, False)])
def test_the_predictor_runs_an_auto_model_in_the_layout_of_its_precision(monkeypatch, trained_in, precision, native,
                                                                         expected):
    _cpu(monkeypatch, native=native, avx512=False)
    model = _module("auto")
    model.set_channels_last(trained_in)  # whatever layout training ran in
    predictor = Predictor(model, SPEC, precision=precision)
    assert predictor._channels_last is expected
    for graph in (predictor.depth, predictor.pose, predictor.ground):
        assert _layouts(graph) == {expected}


def test_the_predictors_layout_gives_the_same_outputs():
    frames = torch.rand(2, 3, 64, 160)
    K = torch.tensor([[[92.8, 0.0, 80.0], [0.0, 123.0, 32.0], [0.0, 0.0, 1.0]]])
    outs = []
    for layout in (False, True):
        model = _module(layout)
        outs.append(Predictor(model, SPEC).infer(frames[:1], frames[1:], K))
    for key in ("depth", "normal", "height", "s_T_t", "H"):
        a, b = outs[0][key], outs[1][key]
        assert torch.allclose(torch.as_tensor(a), torch.as_tensor(b), rtol=1e-4, atol=1e-5), key


def test_bench_precisions():
    assert parse_precisions("both") == ["fp32", "bf16"]
    assert parse_precisions("fp32,bf16,fp32") == ["fp32", "bf16"]
    assert parse_precisions("auto") == ["bf16" if hardware.cpu_has_native_bf16() else "fp32"]
    with pytest.raises(SystemExit, match="--precision: unknown precision 'fp16'"):
        parse_precisions("fp16")
