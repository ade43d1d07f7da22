"""(Re)write the model card of every shipped policy: the hub header and the body a hub user acts on.

Usage: python scripts/write_cards.py
Each card's facts (what it was trained on, the command, the commit; ``scripts/ship_policy.py`` writes them
when a checkpoint ships) and the JSON of every figure recorded then are read back from the card and kept; the
rest (how to use, how to rebuild, limitations, results with each metric defined) comes from
``idbf_lr.policies.cards.card_body``. The headline metrics below are measured figures quoted from
docs/RESULTS.md (commands and seeds there) and from the research journal; this script only puts them where the
hub reads them. ``tests/test_docs_links.py`` checks every reference in the cards.
"""

from __future__ import annotations

from pathlib import Path

from idbf_lr.policies.cards import (
    CardContent,
    Metric,
    card_body,
    card_data,
    card_facts,
    card_json,
    write_card,
)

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
# Where the figures are explained: (repository path#anchor, title).
RESULTS = {
    "nav": [("docs/RESULTS.md#nav-top-down-navigation", "Nav")],
    "driving": [("docs/RESULTS.md#driving-egocentric-driving", "Driving")],
}
SHORT_OF = ("docs/RESULTS.md#what-still-falls-short-and-why", "What still falls short, and why")
BC_RESULTS = (
    "docs/journal/2026-research-log.md#bc-density-issue-3-section-4",
    "the research journal's BC density",
)
# The recipe stage each shipped checkpoint is (idbf_lr/recipes.py), and the dataset its stage reads.
STAGES = {
    ("nav", "idbf"): "idbf_support",
    ("driving", "idbf"): "idbf",
    ("nav", "bc_density"): "bc",
    ("driving", "bc_density"): "bc",
}
NOTES = {
    (
        "driving",
        "idbf",
    ): "The driving iDBF's latent remembers 40 frames and settles for 10 steps after a reset "
    "(`filter_memory_frames`, `filter_settle_steps` in its config; every filter built from it uses them).",
    (
        "nav",
        "bc_density",
    ): "Measured with `idbf-lr eval-model --policy.path policies/nav/bc_density --root "
    "data/idbf_nav`. For scale: one Gaussian fit to the same actions scores 1.299 nats, a uniform density "
    "on [-1, 1]^2 1.386: the nav density is barely "
    "state-dependent, which is why the iDBF's sampler thresholds its ratio to the action marginal.",
    ("driving", "bc_density"): "Measured with `idbf-lr eval-model --policy.path "
    "policies/driving/bc_density --root data/idbf_driving`. For scale: one Gaussian fit to the same actions scores 0.218 nats, a uniform "
    "density on [-1, 1]^2 1.386.",
}


def wrap_command(env: str) -> str:
    return (
        f"idbf-lr wrap --policy.path idbf_reference --idbf policies/{env}/idbf --env {env} \\\n"
        f"  --output-dir policies/{env}/filtered_reference --link-idbf"
    )


def content(env: str, kind: str, text: str) -> CardContent:
    """What the card of ``policies/<env>/<kind>`` says, from its current text (facts, recorded JSON)."""
    folder = f"policies/{env}/{kind}"
    if kind == "filtered_reference":
        return CardContent(
            kind,
            env,
            folder,
            facts=[
                f"- **Base policy:** the paper's reference controller pi_ref for {env} (`idbf_reference`, "
                "in `base_policy/`)",
                f"- **Barrier:** the shipped `policies/{env}/idbf`, recorded relative to this folder "
                "(`../idbf`; `push_to_hub` uploads a copy under `barrier/`); its own card says how it was trained",
                "- **Filter settings:** the evaluation's defaults: the env's action box and fallback action, the "
                "barrier checkpoint's margin b0, the out-of-distribution fallback on",
            ],
            reproduce=[wrap_command(env)],
            results=[*RESULTS[env], SHORT_OF],
            notes=[
                "The metrics are the iDBF rows of Table 1, measured with the same filter built in Python "
                "(`tests/filters/test_lerobot_native.py` checks that both act alike)."
            ],
        )
    stage = STAGES[(env, kind)]
    return CardContent(
        kind,
        env,
        folder,
        facts=card_facts(text),
        reproduce=[
            f"bash scripts/reproduce.sh {env}   # every dataset and stage of {env}, then its evaluation",
            f"# this checkpoint is the recipe stage {stage}: outputs/reproduce/train/{env}_{stage}",
        ],
        results=[BC_RESULTS] if kind == "bc_density" else [*RESULTS[env], SHORT_OF],
        notes=[NOTES[(env, kind)]] if (env, kind) in NOTES else [],
        measured_json=card_json(text),
    )


def main() -> None:
    for (env, kind), metrics in HEADLINE.items():
        folder = POLICIES / env / kind
        policy_type = "safety_filtered" if kind == "filtered_reference" else kind
        data = card_data(policy_type, env, POLICY_DATASETS.get((env, kind), DATASETS[env]), metrics)
        text = (folder / "README.md").read_text()
        print(write_card(folder, data, card_body(content(env, kind, text), policy_type, metrics)))


if __name__ == "__main__":
    main()
