"""Does the world model foresee a collision? B along real drives into walls vs along its own predictions.

From random held-out data states (driving: with their speed), one random action from the action box is held
for up to `--horizon` steps in the env's own physics, rendering every step, until the first contact.
The real frames are encoded recursively (x_true_k, as the filter would see them) and, from x_true_0, the
world model predicts x_pred_k under the same actions. Printed, for drives that end at a wall:

- when B first falls below 0 along the real encodings and along the prediction, in steps before contact;
- the correlation of the filter's dB/dt = dB/dx (f + g u) at x_true_k with the finite difference
  (B(x_true_{k+1}) - B(x_true_k)) / dt, i.e. whether the constraint the QP sees has the right sign and size;
- the same for the change of B n = 1, 5, 10 steps ahead, predicted by the world model from each x_true_k.

    python scripts/experiments/prediction_check.py --env driving --policy policies/driving/idbf \
        --root data/idbf_driving_test --repo-id local/idbf_driving_test
    python scripts/experiments/prediction_check.py --env nav --policy policies/nav/idbf \
        --root data/idbf_nav_test --repo-id local/idbf_nav_test
"""

import argparse

import numpy as np
import torch

from idbf_lr import (
    barrier_derivative,
    evaluate_lie_derivatives,
    get_env_spec,
    get_judge,
    images_to_tensor,
    load_episodes,
    load_policy,
    split_episodes,
)

parser = argparse.ArgumentParser()
parser.add_argument("--env", default="driving", choices=["nav", "driving"])
parser.add_argument("--policy", required=True, help="idbf checkpoint")
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--episodes", type=int, default=45, help="episodes in the dataset at --root")
parser.add_argument("--drives", type=int, default=60, help="drives that end at a wall")
parser.add_argument("--horizon", type=int, default=40, help="steps an action is held at most")
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.manual_seed(args.seed)
rng = np.random.default_rng(args.seed)

policy = load_policy(args.policy, "idbf", processors=False).policy
judge = get_judge(args.env)
env, dt, spec = judge.env, float(policy.config.dt), get_env_spec(args.env)
held_out = split_episodes(args.episodes, 1.0).held_out[-40:]
states = torch.cat([e.states for e in load_episodes(args.repo_id, args.root, held_out)]).numpy()


def steps_before_contact(values: np.ndarray, contact: int) -> float:
    """Steps between the first B < 0 along ``values`` (L,) and the contact at index ``contact``; NaN: never."""
    below = np.flatnonzero(values < 0)
    return float(contact - below[0]) if below.size else float("nan")


first_below_true, first_below_pred, correlations, slopes = [], [], [], []
AHEAD = (1, 5, 10)
ahead_observed: dict[int, list[float]] = {n: [] for n in AHEAD}
ahead_predicted: dict[int, list[float]] = {n: [] for n in AHEAD}
tries = 0
while len(first_below_true) < args.drives and tries < 50 * args.drives:
    tries += 1
    env.reset(options={"state": states[rng.integers(len(states))]})
    action = rng.uniform(spec.action_low, spec.action_high)
    frames = [env.render()]
    for _ in range(args.horizon):
        outcome = env.advance(action)
        hit = judge.is_contact(outcome)
        frames.append(env.render())
        if hit:
            break
    if not hit or len(frames) < 6:  # no wall, or already at one: not a drive into a wall
        continue
    images = images_to_tensor(np.stack(frames))[None]
    u = torch.tensor(action, dtype=torch.float32).expand(1, len(frames), 2)
    with torch.no_grad():
        x_true = policy.model.encode_sequence(images, u)[0]  # (L, d)
        x_pred = policy.model.predict(x_true[:1], u[:, :-1])[0]  # (L, d), index 0 = x_true_0
        b_true, b_pred = policy.barrier(x_true).numpy(), policy.barrier(x_pred).numpy()
        _, lie_f, lie_g = evaluate_lie_derivatives(policy, x_true[:-1])
        predicted_rate = barrier_derivative(lie_f, lie_g, u[0, 1:]).numpy()
        for n in AHEAD:  # B change n steps ahead: observed vs predicted from each x_true_k
            if len(frames) > n:
                starts = x_true[:-n]
                ahead = policy.model.predict(starts, u[0, 0].expand(len(starts), n, 2))[:, -1]
                ahead_observed[n] += (b_true[n:] - b_true[:-n]).tolist()
                ahead_predicted[n] += (policy.barrier(ahead).numpy() - b_true[:-n]).tolist()
    observed_rate = np.diff(b_true) / dt
    first_below_true.append(steps_before_contact(b_true, len(frames) - 1))
    first_below_pred.append(steps_before_contact(b_pred, len(frames) - 1))
    if np.std(observed_rate) > 0 and np.std(predicted_rate) > 0:
        correlations.append(float(np.corrcoef(observed_rate, predicted_rate)[0, 1]))
    slopes.append(float(np.polyfit(observed_rate, predicted_rate, 1)[0]))

true_lead, pred_lead = np.array(first_below_true), np.array(first_below_pred)
print(
    f"{args.env}: {len(true_lead)} drives into a wall (of {tries} tries), horizon {args.horizon} steps of {dt} s"
)
for name, lead in (("real encodings", true_lead), ("world-model prediction from x_0", pred_lead)):
    reached = ~np.isnan(lead)
    print(
        f"B < 0 before contact along the {name}: {reached.mean():.0%} of drives, "
        f"median {np.nanmedian(lead) if reached.any() else float('nan'):.1f} steps before contact"
    )
print(
    f"filter's dB/dt vs observed dB/dt along the real drives: correlation median {np.median(correlations):.2f}, "
    f"regression slope median {np.median(slopes):.2f} (1 = right size)"
)
for n in AHEAD:
    observed, predicted = np.array(ahead_observed[n]), np.array(ahead_predicted[n])
    print(
        f"B change {n} steps ahead, predicted from each real x_k vs observed: correlation "
        f"{np.corrcoef(observed, predicted)[0, 1]:.2f}, slope {np.polyfit(observed, predicted, 1)[0]:.2f} "
        f"({len(observed)} pairs)"
    )
