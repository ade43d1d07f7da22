"""Held-out quality functions: episode split, world-model errors, BC NLL against a Gaussian fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from idbf_lr.eval.model_report import (
    evaluate_bc_density,
    evaluate_checkpoint,
    evaluate_world_model,
    gaussian_nll,
    quadratic_readout_r2,
)
from idbf_lr.policies.loading import load_policy


def test_gaussian_nll_matches_the_closed_form() -> None:
    rng = np.random.default_rng(0)
    train = rng.normal([0.2, -0.1], [0.5, 0.3], size=(4000, 2))
    test = rng.uniform(-1, 1, size=(50, 2))
    mean, cov = train.mean(0), np.cov(train, rowvar=False)
    diff = test - mean
    maha = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
    expected = np.mean(0.5 * maha + 0.5 * np.log(np.linalg.det(cov)) + math.log(2 * math.pi))
    assert gaussian_nll(train, test, ridge=0.0) == pytest.approx(expected, rel=1e-9)


def test_world_model_report_on_held_out_episodes(trained_runs, random_nav_dataset) -> None:
    ckpt = trained_runs["latent_world_model"].checkpoint(2)
    report = evaluate_world_model(ckpt, random_nav_dataset.root, random_nav_dataset.repo_id)
    # 1 held-out episode of 20 frames, sequences of 5 frames starting every 4 frames: 0, 4, 8, 12.
    assert report["num_heldout_episodes"] == 1 and report["num_sequences"] == 4
    assert report["horizon_s"] == pytest.approx(2 * 0.02)
    for key in ("ae_image_mse", "pred_image_mse", "pred_image_mse_all_k", "latent_pred_error"):
        assert 0 <= report[key] < 1, key  # images in [0, 1]
    assert report["latent_error_ratio"] == pytest.approx(
        report["latent_pred_error"] / report["latent_constant_error"]
    )
    assert 0 < report["mean_frame_image_mse"] < 1
    assert "state_readout_r2" not in report  # 20 frames: too few for a 10-feature fit
    assert evaluate_checkpoint(ckpt, random_nav_dataset.root, random_nav_dataset.repo_id) == report


def test_quadratic_readout_is_exact_for_a_quadratic_map_and_zero_for_noise() -> None:
    import torch

    g = torch.Generator().manual_seed(0)
    latents = torch.randn(400, 3, generator=g)
    states = torch.stack([latents[:, 0] * latents[:, 1] + 2 * latents[:, 2], latents[:, 1] ** 2], dim=1)
    assert quadratic_readout_r2(latents, states) == pytest.approx(1.0, abs=1e-9)
    noise = torch.randn(400, 2, generator=g)
    assert quadratic_readout_r2(latents, noise) < 0.1


def test_bc_density_report_compares_with_a_single_gaussian(trained_runs, random_nav_dataset) -> None:
    ckpt = trained_runs["bc_density"].checkpoint(2)
    report = evaluate_bc_density(ckpt, random_nav_dataset.root, random_nav_dataset.repo_id)
    assert report["num_heldout_frames"] == 20 and report["num_heldout_episodes"] == 1
    assert report["uniform_nll"] == pytest.approx(2 * math.log(2))
    assert report["nll_gain_vs_gaussian"] == pytest.approx(report["gaussian_nll"] - report["heldout_nll"])
    # Independent check of the held-out NLL: score the last episode's frames through the loaded policy.
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy, pre, _ = load_policy(ckpt)
    ds = LeRobotDataset(random_nav_dataset.repo_id, root=random_nav_dataset.root, episodes=[2])
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=20))))
    with torch.no_grad():
        nll = float(-policy.log_prob(batch, batch["action"].unsqueeze(1)).mean())
    assert report["heldout_nll"] == pytest.approx(nll, rel=1e-5)


def test_evaluators_refuse_the_wrong_policy_type(trained_runs, random_nav_dataset) -> None:
    with pytest.raises(ValueError, match="needs a latent_world_model policy"):
        evaluate_world_model(
            trained_runs["bc_density"].checkpoint(2), random_nav_dataset.root, random_nav_dataset.repo_id
        )
