"""The training benchmark measures what it says (a smoke test of its bookkeeping, not a timing test)."""

from roadsfm.bench import bench_train, make_batch


def test_make_batch_follows_the_sample_dict_layout():
    batch = make_batch(2, 64, 160, frames=3)
    assert batch["image"].shape == (2, 3, 3, 64, 160) and batch["K"].shape == (2, 3, 3)
    assert batch["road_mask"].shape == (2, 1, 64, 160) and batch["road_mask"].sum() > 0


def test_smoke_bench_train_reports_consistent_throughput():
    result = bench_train(64, 160, batch_size=2, precision="fp32", steps=2, warmup=1)
    assert result["images_per_s"] == 2 / result["step_s"]
    for part in ("depth_net", "pose_net", "ground_net", "losses"):
        assert result[f"{part}_s"] > 0 and result[f"{part}_share"] == result[f"{part}_s"] / result["step_s"]
