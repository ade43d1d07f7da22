"""scripts/ship_policy.py: what a shipped folder holds, its run-time margin, and what it refuses."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from idbf_lr.policies.loading import load_policy

REPO = Path(__file__).resolve().parents[2]


def _ship_module():
    spec = importlib.util.spec_from_file_location("ship_policy", REPO / "scripts" / "ship_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_shipping_an_idbf_keeps_only_loadable_files_and_records_its_margin(tmp_path) -> None:
    ship = _ship_module().ship
    target = ship(
        REPO / "policies" / "nav" / "idbf", "nav", "idbf", "cmd", "data", {"auc": 1.0}, 0.25, tmp_path
    )
    assert target == tmp_path / "nav" / "idbf"
    config = json.loads((target / "config.json").read_text())
    assert config["filter_margin"] == 0.25
    assert config["world_model_path"] is None and config["bc_density_path"] is None
    assert "b0 (`filter_margin`):** 0.25" in (target / "README.md").read_text()
    assert load_policy(target, "idbf").policy.filter_margin == 0.25


def test_a_margin_on_a_non_idbf_checkpoint_is_refused_before_anything_is_written(tmp_path) -> None:
    ship = _ship_module().ship
    with pytest.raises(SystemExit, match="idbf checkpoints only"):
        ship(REPO / "policies" / "nav" / "bc_density", "nav", "bc_density", "c", "d", None, 0.1, tmp_path)
    assert not (tmp_path / "nav").exists()


@pytest.mark.parametrize("folder", ["nav/idbf", "nav/bc_density", "driving/idbf", "driving/bc_density"])
def test_shipped_model_cards_carry_hub_metadata(folder) -> None:
    from huggingface_hub import ModelCard

    card = ModelCard.load(REPO / "policies" / folder / "README.md")
    assert card.data.license == "apache-2.0" and card.data.library_name == "lerobot"
    assert {"lerobot", "idbf-lr", *folder.split("/")} <= set(card.data.tags)
    assert json.loads((REPO / "policies" / folder / "config.json").read_text())["pretrained_path"] is None
