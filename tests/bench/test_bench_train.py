"""`idbf-lr bench train`: plain vs frame-cached pipeline vs bare networks, in one run."""

from __future__ import annotations

from idbf_lr.bench.train import benchmark_training


def test_benchmark_training_times_every_pipeline_on_the_same_batches(tiny_nav_dataset, tmp_path):
    repo_id, root = tiny_nav_dataset
    result = benchmark_training(
        "latent_world_model",
        repo_id,
        str(root),
        batch_size=4,
        steps=2,
        overrides={"T_pred": 1, "N_dyn": 1, "ensemble_size": 2},
        cached_workers=(0, 1),
        cache_dir=str(tmp_path),
        min_seconds=0.0,
    )
    for key in ("bare", "plain", "cached_w0", "cached_w1"):
        assert result[f"{key}_samples_per_s"] > 0, key
    assert result["cached_workers"] == 0
    assert result["cached_pipeline_overhead"] == result["cached_w0_pipeline_overhead"] < 1.0
    assert result["frame_store_build_s"] >= 0.0
    assert any(tmp_path.iterdir())  # the store was built in the given cache folder
