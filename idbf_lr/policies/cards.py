"""Model cards of shipped policies, written with ``huggingface_hub``'s ``ModelCard`` / ``ModelCardData``.

Data flow: checkpoint folder -> **card** -> the hub. A card's YAML header carries what the hub indexes
(license, ``library_name: lerobot``, ``pipeline_tag: robotics``, tags, the datasets it was trained or
measured on, and its headline metrics as ``model-index`` results); its body, ``card_body``, says what a hub
user needs to act: how to use it (the lines that load and wrap it), what it was trained on and the command
that reproduces it, its limitations, and its results with each metric defined. ``scripts/write_cards.py``
writes the shipped cards; ``scripts/ship_policy.py`` writes a new checkpoint's first card (its facts block).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

DESCRIPTIONS = {
    "idbf": "in-distribution barrier function (latent world model + barrier) for the iDBF-QP safety filter",
    "bc_density": "mixture-density behaviour-cloning model of the demonstrations (the iDBF's contrastive sampler)",
    "safety_filtered": "a policy filtered by the iDBF-QP safety filter (base policy + iDBF, one checkpoint)",
    "latent_world_model": "latent world model: recursive image encoder, decoder, control-affine latent ODE",
}
# What counts as a collision in each env (docs/RESULTS.md), for the metric definitions.
COLLISION = {
    "nav": "the robot's centre in the obstacle's keep-out zone or outside the room",
    "driving": "the car touching a wall",
    "push": "the robot outside the data's central square",
}
# The card's "Limitations" (docs/RESULTS.md, "What still falls short, and why"): what holds for every filter
# ("filter"), for the filters of an env, and for a kind.
LIMITATIONS = {
    "filter": [
        "It keeps a policy near the demonstrations it was trained on; that is not the same as safe. It knows "
        "only this simulator's camera images and actions: on another robot, scene or camera it means nothing. "
        "Train a barrier on your own robot's data (`idbf-lr train`, docs/own-dataset.md in the repository).",
        "Its run-time margin was chosen on validation rollouts of the same simulator, scored by a privileged "
        "judge (true positions and contacts); a robot of your own has neither (`idbf-lr check --calibrate` "
        "sets a margin from data alone).",
    ],
    "nav": [
        "Nav needs its margin b0 = 0.1: with the paper's B >= 0 alone (b0 0), 63.19 % of the time in collision "
        "on 100 validation episodes; a robot whose centre is 0.5 m outside the room can look in-distribution "
        "(the renderer clips it at the image edge).",
    ],
    "driving": [
        "Driving's prediction gate is not met (Lie-derivative correlation 0.82, target 0.9); the margin is "
        "sharp (on 20 validation episodes b0 0.15 gives 4.38 %: one car grazes the inner wall and stays); a car stopped against a wall "
        "is off the data and the fallback keeps braking.",
    ],
}
KIND_LIMITATIONS = {
    "bc_density": [
        "A BC density is not a safety filter: it is the iDBF's contrastive sampler and the BC baseline.",
        "It models this simulator's demonstrations, conditioned on the simulator's privileged true state "
        "(`observation.state`): it means nothing for another robot's data.",
    ],
    "safety_filtered": [
        "Its base policy is the paper's reference controller pi_ref, which reads the privileged goal and state "
        "of the simulator: it is a demonstration of the filter, not a policy for a robot."
    ],
}
# What each headline metric is, for the card's results table ({collision}: the env's rule above).
METRIC_DEFINITIONS = {
    "table1_collision_rate_percent": "% of the time in collision ({collision}), mean over the episodes",
    "collision_rate_percent": "% of the time in collision ({collision}), mean over the episodes",
    "table1_intervention": "cumulative intervention: the sum over steps of the squared distance between the "
    "applied action and pi_ref's, each action dimension normalised to [-1, 1], mean over the episodes "
    "(0 for pi_ref)",
    "table1_distance_driven_m_worst": "distance driven along the corridor's centre-line in the 50 s episode, "
    "worst episode (m)",
    "robust_suite_goals_reached_percent": "% of the reachable goals reached within 0.5 m, 100 random episodes",
    "auc_safe_vs_collision": "ROC AUC of B: held-out safe states ranked above rendered collision states "
    "(1: always; 0.5: chance)",
    "prediction_check_lie_correlation": "correlation of the Lie derivative the QP constrains with the "
    "observed change of B along 60 drives into walls (the gate asks >= 0.9)",
    "held_out_nll": "negative log-likelihood of held-out actions (nats; lower is better)",
}


# How to rebuild the checkpoint: a trained one (False), a filtered one (True).
REBUILD = {
    False: "The datasets named `local/...` are local LeRobot datasets, not on the hub: `idbf-lr collect` makes "
    "them (the commands above). To rebuild this checkpoint from the recipes (`idbf_lr/recipes.py`; "
    "`tests/test_recipes.py` checks them against this folder's config), collect every dataset and train every "
    "stage:",
    True: "It is made from the shipped barrier by:",
}
# How the card's results were measured, before the references that give each figure's command.
MEASURED = {
    "idbf": "Measured once on test seeds after the run-time settings were chosen on validation seeds; every "
    "figure's command, seed and commit, and the paper's numbers beside them: ",
    "bc_density": "Measured on the last 10 % of the training dataset's episodes, which training left out; "
    "the command and the baselines: ",
}


@dataclass(frozen=True)
class Metric:
    """One headline number: ``name`` (what it is), ``value``, and the dataset or protocol it was measured on."""

    name: str
    value: float
    measured_on: str


@dataclass
class CardContent:
    """What a shipped policy's card says beyond its header.

    ``folder``: the checkpoint's path in the repository (``policies/nav/idbf``); ``facts``: the markdown
    bullets of what it was trained on and how (``scripts/ship_policy.py`` writes them, ``card_facts`` reads them
    back); ``reproduce``: shell lines that rebuild it; ``results``: ``docs/...md#anchor`` references with a
    title; ``notes``: paragraphs after the results; ``measured_json``: every figure recorded when it shipped.
    """

    kind: str
    env: str
    folder: str
    facts: list[str]
    reproduce: list[str]
    results: list[tuple[str, str]]
    notes: list[str] = field(default_factory=list)
    measured_json: str | None = None


def card_data(kind: str, env: str, datasets: list[str], metrics: list[Metric] | tuple[Metric, ...] = ()):
    """The ``ModelCardData`` of a shipped policy of type ``kind`` for ``env``; of ``datasets`` the header
    lists only those on the hub (a ``local/...`` one is named in the card's text, not as a hub dataset)."""
    from huggingface_hub import EvalResult, ModelCardData

    results = [
        EvalResult(
            task_type="robotics",
            task_name=f"{env} safety filter",
            dataset_type=m.measured_on,
            dataset_name=m.measured_on,
            metric_type=m.name,
            metric_name=m.name,
            metric_value=m.value,
        )
        for m in metrics
    ]
    return ModelCardData(
        license="apache-2.0",
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=["lerobot", "idbf-lr", "safety-filter", "in-distribution-barrier-function", kind, env],
        datasets=[d for d in datasets if not d.startswith("local/")] or None,
        model_name=f"idbf-lr {kind} ({env})",
        eval_results=results or None,
        model_description=DESCRIPTIONS.get(kind, kind),
    )


def write_card(folder: str | Path, data, body: str) -> Path:
    """``folder/README.md`` = the YAML header of ``data`` (a ``ModelCardData``) and ``body`` (markdown)."""
    from huggingface_hub import ModelCard

    path = Path(folder) / "README.md"
    ModelCard(f"---\n{data.to_yaml()}\n---\n\n{body.strip()}\n").save(path)
    return path


def card_facts(text: str) -> list[str]:
    """The facts bullets (``- **Data:** ...``) of a card's body, in order."""
    return [line for line in text.splitlines() if re.match(r"^- \*\*[^*]+:\*\* ", line)]


def card_json(text: str) -> str | None:
    """The first ```` ```json ```` block of a card's body (the figures recorded when it shipped), or None."""
    match = re.search(r"```json\n(.*?)\n```", text, flags=re.DOTALL)
    return match.group(1) if match else None


def usage(policy_type: str, env: str, folder: str) -> str:
    """The card's "How to use": the lines that load the checkpoint and put it to work."""
    if policy_type == "safety_filtered":
        return f"""With idbf-lr installed (`pip install -e .` in its repository: the LeRobot plugin that registers
the policy types and the envs), run it in LeRobot's own evaluation:

<!-- illustrative: the repository's policies/ folder; on the hub, pass the repo id instead -->
```bash
lerobot-eval --policy.path={folder} --env.type=idbf_{env} \\
  --eval.n_episodes=2 --eval.batch_size=2 --policy.device=cpu
```

or load it in Python, where each step's filter diagnostics are kept:

<!-- illustrative: batch is an observation of the idbf_{env} env as lerobot-eval gives it -->
```python
from idbf_lr import SafetyFilteredPolicy

# a folder or a hub repo id
policy = SafetyFilteredPolicy.from_pretrained("{folder}")
action = policy.select_action(batch)  # policy.last_diagnostics: B, status and intervention per env
```"""
    if policy_type == "idbf":
        return f"""Put it in front of any LeRobot policy whose camera and actions are this env's (64 x 64 RGB
`observation.image`, 2-D actions):

<!-- illustrative: your_policy is any LeRobot policy for the idbf_{env} env -->
```python
from idbf_lr import IDBFPolicy, SafetyFilteredConfig, SafetyFilteredPolicy

barrier = IDBFPolicy.from_pretrained("{folder}")  # a folder or a hub repo id
safe = SafetyFilteredPolicy.from_barrier_model(your_policy, barrier, SafetyFilteredConfig())
```

or write one filtered checkpoint that `lerobot-eval` and `lerobot-record` load as `--policy.path`:

<!-- illustrative: outputs/my_policy is a saved LeRobot policy of your own -->
```bash
idbf-lr wrap --policy.path outputs/my_policy --idbf {folder} --env {env} --output-dir outputs/my_policy_filtered
```"""
    return f"""It is a part of the iDBF's training, and the BC baseline of the evaluation:

<!-- illustrative: the flags name this checkpoint in the other commands -->
```bash
idbf-lr train --env {env} --policy.type idbf --root data/idbf_{env} --bc-density {folder} \\
  --init-from outputs/{env}_wm/checkpoints/last/pretrained_model    # the contrastive sampler reads it
idbf-lr eval --env {env} --bc-density {folder} --methods pi_ref bc  # the BC density filter baseline
```

In Python: `load_policy("{folder}", "bc_density").policy` (`from idbf_lr import load_policy`)."""


def results_table(env: str, metrics: list[Metric] | tuple[Metric, ...]) -> str:
    """The headline metrics as a markdown table, each with what it is and where it was measured."""
    rows = ["| metric | value | measured on | what it is |", "|---|---|---|---|"]
    for m in metrics:
        definition = METRIC_DEFINITIONS[m.name].format(collision=COLLISION.get(env, "a collision"))
        rows.append(f"| `{m.name}` | {m.value:g} | {m.measured_on} | {definition} |")
    return "\n".join(rows)


def card_body(content: CardContent, policy_type: str, metrics: list[Metric] | tuple[Metric, ...]) -> str:
    """The markdown body of a shipped policy's card (``write_card`` adds the header)."""
    env = content.env
    title = "filtered reference" if policy_type == "safety_filtered" else policy_type
    limits = KIND_LIMITATIONS.get(policy_type, [])
    if policy_type != "bc_density":
        limits = [*LIMITATIONS["filter"], *LIMITATIONS.get(env, []), *limits]
    sections = [
        f"# idbf-lr {title} for `{env}`",
        f"A LeRobot policy of type `{policy_type}` from idbf-lr, "
        f"{DESCRIPTIONS.get(policy_type, policy_type)}, for the `{env}` simulator of the paper *In-Distribution "
        "Barrier Functions: Self-Supervised Policy Filters that Avoid Out-of-Distribution States* "
        "(Castañeda et al., L4DC 2023). In the idbf-lr repository it is `" + content.folder + "`.",
        "## How to use",
        usage(policy_type, env, content.folder),
        "## Training",
        "\n".join(content.facts),
        REBUILD[policy_type == "safety_filtered"],
        "<!-- illustrative: "
        + ("rewrites the shipped folder" if policy_type == "safety_filtered" else "hours on a CPU")
        + " -->\n```bash\n"
        + "\n".join(content.reproduce)
        + "\n```",
        "## Limitations",
        "\n".join(f"- {line}" for line in limits),
        "## Results",
        results_table(env, metrics),
        MEASURED.get(policy_type, MEASURED["idbf"])
        + "; ".join(f"{title} (`{ref}`)" for ref, title in content.results)
        + " in the idbf-lr repository.",
        *content.notes,
    ]
    if content.measured_json:
        sections.append(
            "<details><summary>Every figure recorded when it shipped (JSON)</summary>\n\n```json\n"
            + content.measured_json
            + "\n```\n\n</details>"
        )
    return "\n\n".join(sections) + "\n"


def replace_card_data(folder: str | Path, data) -> Path:
    """Give the card in ``folder`` the header ``data``, keeping its body."""
    from huggingface_hub import ModelCard

    path = Path(folder) / "README.md"
    card = ModelCard.load(path)
    return write_card(folder, data, card.text)
