"""The benchmarks measure what they say (smoke tests of their bookkeeping, not timing tests)."""

from train_helpers import tiny_overrides

from roadsfm.bench import bench_loader, bench_train, make_batch


def test_make_batch_follows_the_sample_dict_layout():
    batch = make_batch(2, 64, 160, frames=3)
    assert batch["image"].shape == (2, 3, 3, 64, 160) and batch["K"].shape == (2, 3, 3)
    assert batch["road_mask"].shape == (2, 1, 64, 160) and batch["road_mask"].sum() > 0


def test_smoke_bench_train_reports_consistent_throughput_and_the_fast_paths_agreement():
    result = bench_train(64, 160, batch_size=2, precision="fp32", steps=2, warmup=1, overrides=["model.compile_photometric=false"])
    assert result["images_per_s"] == 2 / result["step_s"] and result["first_step_s"] > 0
    for part in ("depth_net", "pose_net", "ground_net", "losses"):
        assert result[f"{part}_s"] > 0 and result[f"{part}_share"] == result[f"{part}_s"] / result["step_s"]
    assert result["fused_photometric"] and not result["compiled"]
    # tests/test_fused_losses.py's float32 tolerances (on pixel noise, at Monodepth2's near-still start)
    assert result["fast_path_loss_rel_diff"] < 1e-5 and result["fast_path_grad_rel_diff"] < 1e-3
    assert 0.1 < result["peak_memory_gib"] < 64


def test_smoke_bench_loader_reports_samples_per_second_of_the_configs_loader(tiny_world):
    overrides = [o for o in tiny_overrides(tiny_world) if o.startswith("data.")]
    result = bench_loader(overrides, batches=2, warmup=1)
    assert (result["batch_size"], result["num_workers"], result["height"], result["width"]) == (2, 0, 64, 160)
    assert result["samples_per_s"] == 2 / result["batch_s"]
