"""(Re)write the hub header of every shipped model card, and the cards of the filtered policies.

Usage: python scripts/write_cards.py
The headline metrics below are measured figures quoted from docs/RESULTS.md (commands and seeds there) and
from each card's own Metrics block; this script only puts them where the hub reads them.
"""

from __future__ import annotations

from pathlib import Path

from idbf_lr.policies.cards import Metric, card_data, replace_card_data, write_card

POLICIES = Path(__file__).resolve().parents[1] / "policies"
DATASETS = {
    "nav": ["local/idbf_nav", "local/idbf_nav_test"],
    "driving": ["local/idbf_driving", "local/idbf_driving_test"],
}
# Policies trained on another dataset than their env's default.
POLICY_DATASETS = {("driving", "idbf"): ["local/idbf_driving_rest", "local/idbf_driving_test"]}
TABLE1 = {"nav": "Table 1 nav (20 episodes, seed 0)", "driving": "Table 1 driving (20 episodes, seed 0)"}
HEADLINE = {
    ("nav", "idbf"): [
        Metric("auc_safe_vs_collision", 0.986, "local/idbf_nav_test"),
        Metric("table1_collision_rate_percent", 0.0, TABLE1["nav"]),
        Metric("table1_intervention", 66.0, TABLE1["nav"]),
        Metric("robust_suite_goals_reached_percent", 87.0, "nav robustness suite (seeds 5000+)"),
    ],
    ("driving", "idbf"): [
        Metric("table1_collision_rate_percent", 0.04, TABLE1["driving"]),
        Metric("table1_intervention", 24.7, TABLE1["driving"]),
        Metric("table1_distance_driven_m_worst", 178.4, TABLE1["driving"]),
        Metric("collision_rate_percent", 0.0, "driving, 60 more episodes (seed 3000)"),
        Metric("prediction_check_lie_correlation", 0.82, "local/idbf_driving_test (60 drives, memory 40)"),
    ],
    ("nav", "bc_density"): [Metric("held_out_nll", 1.246, "local/idbf_nav (last 10 % of episodes)")],
    ("driving", "bc_density"): [Metric("held_out_nll", -0.760, "local/idbf_driving (last 10 % of episodes)")],
    ("nav", "filtered_reference"): [
        Metric("table1_collision_rate_percent", 0.0, TABLE1["nav"]),
        Metric("table1_intervention", 66.0, TABLE1["nav"]),
    ],
    ("driving", "filtered_reference"): [
        Metric("table1_collision_rate_percent", 0.04, TABLE1["driving"]),
        Metric("table1_intervention", 24.7, TABLE1["driving"]),
    ],
}
FILTERED_BODY = """# idbf-lr filtered reference for `{env}`

The paper's reference controller pi_ref for {env} filtered by the shipped iDBF (`../idbf`, recorded
relative to this folder; `push_to_hub` uploads a copy under `barrier/`): a `safety_filtered` LeRobot policy,
made by

```bash
idbf-lr wrap --base idbf_reference --idbf policies/{env}/idbf --env {env} \\
  --output-dir policies/{env}/filtered_reference --link-idbf
```

Run it with LeRobot's own evaluation:

```bash
lerobot-eval --policy.path=policies/{env}/filtered_reference --env.type=idbf_{env} \\
  --eval.n_episodes=2 --eval.batch_size=2 --policy.device=cpu
```

Its filter settings are the evaluation's defaults: the env's action box and fallback action, the
checkpoint's margin b0, the out-of-distribution fallback on. The metrics above are the iDBF rows of
Table 1 in docs/RESULTS.md, measured with the same filter built in Python (a test checks both act alike).
{note}
"""
NOTES = {
    "nav": "",
    "driving": "\nThe driving iDBF's latent remembers 40 frames and settles for 10 steps after a reset "
    '(`filter_memory_frames`, `filter_settle_steps` in its config; docs/journal/2026-research-log.md, "A tracker with finite '
    'memory").\n',
}


def main() -> None:
    for (env, kind), metrics in HEADLINE.items():
        folder = POLICIES / env / kind
        policy_type = "safety_filtered" if kind == "filtered_reference" else kind
        data = card_data(policy_type, env, POLICY_DATASETS.get((env, kind), DATASETS[env]), metrics)
        if kind == "filtered_reference":
            print(write_card(folder, data, FILTERED_BODY.format(env=env, note=NOTES[env])))
        else:
            print(replace_card_data(folder, data))


if __name__ == "__main__":
    main()
