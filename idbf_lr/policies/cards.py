"""Model cards of shipped policies, written with ``huggingface_hub``'s ``ModelCard`` / ``ModelCardData``.

Data flow: checkpoint folder -> **card** -> the hub. A card's YAML header carries what the hub indexes
(license, ``library_name: lerobot``, ``pipeline_tag: robotics``, tags, the datasets it was trained or
measured on, and its headline metrics as ``model-index`` results); its body says where the numbers come from.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

DESCRIPTIONS = {
    "idbf": "in-distribution barrier function (latent world model + barrier) for the iDBF-QP safety filter",
    "bc_density": "mixture-density behaviour-cloning model of the demonstrations (the iDBF's contrastive sampler)",
    "safety_filtered": "a policy filtered by the iDBF-QP safety filter (base policy + iDBF, one checkpoint)",
    "latent_world_model": "latent world model: recursive image encoder, decoder, control-affine latent ODE",
}


@dataclass(frozen=True)
class Metric:
    """One headline number: ``name`` (what it is), ``value``, and the dataset or protocol it was measured on."""

    name: str
    value: float
    measured_on: str


def card_data(kind: str, env: str, datasets: list[str], metrics: list[Metric] | tuple[Metric, ...] = ()):
    """The ``ModelCardData`` of a shipped policy of type ``kind`` for ``env``."""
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
        datasets=list(datasets),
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


def replace_card_data(folder: str | Path, data) -> Path:
    """Give the card in ``folder`` the header ``data``, keeping its body."""
    from huggingface_hub import ModelCard

    path = Path(folder) / "README.md"
    card = ModelCard.load(path)
    return write_card(folder, data, card.text)
