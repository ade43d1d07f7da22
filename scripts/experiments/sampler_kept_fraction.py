"""How many candidate actions an idbf's contrastive sampler keeps as unlikely, on rendered safe nav frames.

The sampler of the checkpoint (its BC density and density threshold) scores uniform candidates in the action box
at 256 safe frames of the nav simulator (``safe_observation_batch``); printed: quantiles of the log density (or
log density ratio) and the share of candidates under the threshold, the ones that become off-data samples in
training. docs/journal quotes:

    python scripts/experiments/sampler_kept_fraction.py CKPT
"""

import sys

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.data.demonstrators import safe_observation_batch

torch.manual_seed(0)
path = sys.argv[1]
sampler = load_policy(path, "idbf", processors=False).policy.sampler
image = safe_observation_batch("nav", 256, 0)["observation.image"]
candidates = sampler.draw_candidates(image.shape[0])
with torch.no_grad():
    log_density = sampler.candidate_log_density(sampler.condition(None, image), candidates).numpy()
threshold = sampler.config.density_threshold
quantiles = np.quantile(log_density, [0.01, 0.05, 0.5, 0.95, 0.99])
print(f"{path}: threshold {threshold} ({sampler.config.threshold_mode}), log of it {np.log(threshold):.3f}")
print(f"  log density quantiles 1/5/50/95/99 %: {np.round(quantiles, 3).tolist()}")
print(f"  candidates kept: {np.mean(log_density < np.log(threshold)):.4f}")
