"""Fast barrier experiments on a frozen world model: latents encoded once, B trained alone, AUC.

Encodes training and test episodes (frames re-rendered from the stored privileged states), then trains
only the barrier on L_iDBF with the IDBFPolicy's own contrastive sampler, printing the loss terms and the
AUC of B on rendered safe vs collision states (sampled and reached, as `idbf-lr eval-barrier` does) every
`--log-every` iterations. `--set name=value` overrides IDBFConfig fields. docs/RESULTS.md ("Sampler
variants", "Session 3"): `--env nav --wm <stage-2 world model> --episodes 300 --steps 1000 --set
threshold_mode=ratio density_threshold=0.3 num_candidates=16 contrastive_steps=10 alpha=5.0` (and
`contrastive_steps=25`), and the driving variants listed there.
"""

import argparse
import glob
import math
import time

import numpy as np
import pyarrow.parquet as pq
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature

from idbf_lr.eval.barrier import NEAR_FAR_M, Geometry, roc_auc
from idbf_lr.policies.idbf.configuration_idbf import IDBFConfig
from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy, idbf_loss_terms

ap = argparse.ArgumentParser()
ap.add_argument("--env", default="nav", choices=["nav", "driving"])
ap.add_argument("--wm", required=True)
ap.add_argument("--bc", default=None, help="default: policies/<env>/bc_density")
ap.add_argument("--root", default=None, help="default: data/idbf_<env>")
ap.add_argument("--test-root", default=None, help="default: data/idbf_<env>_test")
ap.add_argument("--episodes", type=int, default=400)
ap.add_argument("--steps", type=int, default=1500)
ap.add_argument("--set", nargs="*", default=[])
ap.add_argument("--cache", default=None)
ap.add_argument("--log-every", type=int, default=250)
ap.add_argument("--save-latents", default=None, help="write the encoded latents to this .pt file")
a = ap.parse_args()
a.bc = a.bc or f"policies/{a.env}/bc_density"
a.root = a.root or f"data/idbf_{a.env}"
a.test_root = a.test_root or f"data/idbf_{a.env}_test"
torch.manual_seed(0)
np.random.seed(0)


def load(root, n):
    files = sorted(glob.glob(f"{root}/data/*/*.parquet"))
    cols = {"observation.state": [], "action": [], "episode_index": []}
    for f in files:
        t = pq.read_table(f, columns=list(cols))
        for c in cols:
            cols[c].append(
                np.stack(t.column(c).to_numpy(zero_copy_only=False))
                if c != "episode_index"
                else t.column(c).to_numpy()
            )
        if len(np.unique(np.concatenate(cols["episode_index"]))) >= n:
            break
    s, u, e = (np.concatenate(cols[c]) for c in cols)
    keep = e < np.unique(e)[:n].max() + 1
    s, u, e = s[keep], u[keep], e[keep]
    length = 100  # frames per episode in both envs' demonstrations
    return s.reshape(-1, length, s.shape[-1]), u.reshape(-1, length, 2)


base = PreTrainedConfig.from_pretrained(a.wm)
cfg = IDBFConfig(
    input_features=base.input_features,
    output_features=base.output_features,
    world_model_path=a.wm,
    bc_density_path=a.bc,
    device="cpu",
)
cfg.input_features = {**base.input_features}
state_dim = 2 if a.env == "nav" else 4
cfg.input_features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))
for kv in a.set:
    k, v = kv.split("=")
    old = getattr(cfg, k)
    if isinstance(old, bool):
        setattr(cfg, k, v.lower() in ("1", "true"))
    else:
        setattr(cfg, k, type(old)(v) if not isinstance(old, tuple) else tuple(int(x) for x in v.split(",")))
pol = IDBFPolicy(cfg).eval()
for p in pol.model.parameters():
    p.requires_grad_(False)
geo = Geometry(a.env)


@torch.no_grad()
def encode(states, actions):
    num_episodes, length = states.shape[:2]
    x = torch.zeros(num_episodes, cfg.latent_dim)
    u = torch.zeros(num_episodes, 2)
    out = []
    for t in range(length):
        img = geo.render(states[:, t])
        x = pol.model.encode(img, x, u)
        u = torch.from_numpy(actions[:, t]).float()
        out.append(x)
    return torch.stack(out, 1)


t0 = time.time()
S, U = load(a.root, a.episodes)
St, Ut = load(a.test_root, 40)
X = encode(S, U).flatten(0, 1)
Xt = encode(St, Ut).flatten(0, 1)
S, St = (torch.from_numpy(v.reshape(-1, state_dim)).float() for v in (S, St))
U = torch.from_numpy(U.reshape(-1, 2)).float()
print(f"encoded {len(X)} + {len(Xt)} frames in {time.time() - t0:.0f}s", flush=True)


# readout R2 of the latent (quadratic features), fit on train, eval on test
def feats(z):
    return torch.cat([torch.ones(len(z), 1), z, (z[:, :, None] * z[:, None, :]).flatten(1)], 1)


w = torch.linalg.lstsq(feats(X), S).solution
res = ((feats(Xt) @ w - St) ** 2).mean(0)  # driving: global pose, low by construction
tot = St.var(0)
print("quadratic readout R2", (1 - res / tot).tolist(), "rmse m", res.sqrt().tolist())
with torch.no_grad():
    f, g = pol.model.mean_dynamics(X)
    V = f + torch.einsum("ndm,nm->nd", g, U)
rng = np.random.default_rng(0)
coll = geo.collision_states(400, rng)
reached = geo.reached_collision_states(St.numpy(), 400, rng)
with torch.no_grad():
    Xr = pol.encode_still(geo.render(reached))
    Xc = pol.encode_still(geo.render(coll))
    Xs = pol.encode_still(geo.render(St[rng.choice(len(St), 400, replace=False)].numpy()))
if a.save_latents:
    torch.save({"X": X, "Xt": Xt, "Xs": Xs, "Xc": Xc, "S": S, "U": U, "V": V}, a.save_latents)
# Reference: how well the distance to the nearest training latent alone ranks safe above collision states.
nearest_safe = torch.cdist(Xs, X).min(dim=1).values.numpy()
nearest_collision = torch.cdist(Xc, X).min(dim=1).values.numpy()
print(
    f"nearest-training-latent distance: safe {np.median(nearest_safe):.3f} collision {np.median(nearest_collision):.3f}"
    f" AUC {roc_auc(-nearest_safe, -nearest_collision):.3f}",
    flush=True,
)
dist = geo.boundary_distance(S.numpy())
if cfg.normalize_barrier_input:
    pol.barrier_net.fit_input_normalization(X[torch.randint(0, len(X), (512,))])
opt = torch.optim.Adam(pol.barrier_net.parameters(), 1e-3)
kept_near, kept_far = [], []
train_start = time.time()
for it in range(1, a.steps + 1):
    idx = torch.randint(0, len(X), (512,))
    xs = X[idx]
    pol.barrier_net.observe(xs)  # the envelope's running statistics, as IDBFPolicy.forward does
    with torch.no_grad():
        xu, margins, kept = pol.contrastive_samples_with_margins(xs, S[idx], U[idx])
    b, grad = pol.barrier_net.value_and_gradient(xs, create_graph=True)
    lie = (grad * V[idx]).sum(-1)
    terms = idbf_loss_terms(b, pol.barrier_net(xu), lie, cfg.eps_safe, margins, cfg.eps_ascent, cfg.alpha)
    loss = cfg.w_safe * terms["safe"] + cfg.w_unsafe * terms["unsafe"] + cfg.w_ascent * terms["ascent"]
    opt.zero_grad()
    loss.backward()
    opt.step()
    if it % a.log_every == 0 or it == a.steps:
        with torch.no_grad():
            bs, bc = pol.barrier(Xs).numpy(), pol.barrier(Xc).numpy()
            bd = pol.barrier(Xt).numpy()
            br = pol.barrier(Xr).numpy()
        print(
            f"it {it} ({time.time() - train_start:.0f}s) loss {loss.item():.4f} "
            + " ".join(f"{k} {v.item():.4f}" for k, v in terms.items())
            + f" kept {kept.item():.3f} | B data {np.mean(bd):.3f} q05 {np.quantile(bd, 0.05):.3f} B still-safe {bs.mean():.3f} coll {bc.mean():.3f} "
            f"AUC {roc_auc(bs, bc):.3f} coll<0 {(bc < 0).mean():.2f} safe>0 {(bs > 0).mean():.2f} "
            f"reached AUC {roc_auc(bs, br):.3f} reached<0 {(br < 0).mean():.2f}",
            flush=True,
        )
# kept fraction near/far
with torch.no_grad():
    cand = torch.rand(20000, cfg.num_candidates, 2) * 2 - 1
    sel = torch.randint(0, len(X), (20000,))
    keep = (pol.candidate_log_density(S[sel], cand) < math.log(cfg.density_threshold)).float().mean(1).numpy()
d = dist[sel.numpy()]
near_m, far_m = NEAR_FAR_M[a.env]
print("kept all/near/far", keep.mean(), keep[d < near_m].mean(), keep[d > far_m].mean())
if a.cache:
    torch.save(pol.barrier_net.state_dict(), a.cache)
