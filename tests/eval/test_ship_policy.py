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


def test_shipping_records_the_filters_tracker_settings(tmp_path) -> None:
    ship = _ship_module().ship
    source = REPO / "policies" / "nav" / "idbf"
    target = ship(source, "nav", "idbf", "c", "d", None, None, tmp_path, 40, 10)
    policy = load_policy(target, "idbf").policy
    assert (policy.filter_memory_frames, policy.filter_settle_steps) == (40, 10)
    assert policy.filter_margin == load_policy(source, "idbf").policy.filter_margin  # kept
    assert "`filter_memory_frames`):** 40 frames" in (target / "README.md").read_text()


def test_a_margin_on_a_non_idbf_checkpoint_is_refused_before_anything_is_written(tmp_path) -> None:
    ship = _ship_module().ship
    with pytest.raises(SystemExit, match="idbf checkpoints only"):
        ship(REPO / "policies" / "nav" / "bc_density", "nav", "bc_density", "c", "d", None, 0.1, tmp_path)
    assert not (tmp_path / "nav").exists()


SHIPPED = sorted(
    p.parent.relative_to(REPO / "policies").as_posix() for p in (REPO / "policies").glob("*/*/config.json")
)


def test_every_shipped_policy_is_listed() -> None:
    assert {"nav/idbf", "nav/bc_density", "nav/filtered_reference", "driving/idbf"} <= set(SHIPPED)


@pytest.mark.parametrize("folder", SHIPPED)
def test_shipped_model_cards_carry_hub_metadata(folder) -> None:
    from huggingface_hub import ModelCard

    card = ModelCard.load(REPO / "policies" / folder / "README.md")
    assert card.data.license == "apache-2.0" and card.data.library_name == "lerobot"
    assert card.data.pipeline_tag == "robotics"
    assert {"lerobot", "idbf-lr", folder.split("/")[0]} <= set(card.data.tags)
    assert not any(
        d.startswith("local/") for d in card.data.datasets or []
    )  # not on the hub: not in the header
    if not folder.endswith("filtered_reference"):  # a wrapped pi_ref: nothing trained on a dataset
        assert "local/idbf_" in card.text  # the body names the local dataset it was trained on
    assert card.data.eval_results and all(isinstance(r.metric_value, float) for r in card.data.eval_results)
    assert "Metrics {}" not in card.text and "```json\n{}\n```" not in card.text
    assert json.loads((REPO / "policies" / folder / "config.json").read_text())["pretrained_path"] is None


def test_no_shipped_file_names_a_path_on_the_machine_it_was_made_on() -> None:
    suspicious = ("/work/", "/tmp/", "/root/", "/home/", "/Users/", "outputs/train", "C:\\")
    found = [
        f"{path.relative_to(REPO)}: {marker}"
        for path in (REPO / "policies").rglob("*")
        if path.is_file() and path.suffix in (".json", ".md")
        for marker in suspicious
        if marker in path.read_text()
    ]
    assert not found, found


def test_the_wheel_holds_every_shipped_policy(tmp_path) -> None:
    """A non-editable install must run the demo: the shipped checkpoints are package data."""
    import subprocess
    import sys
    import zipfile

    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            str(REPO),
            "-w",
            str(tmp_path),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("lerobot_policy_idbf-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in SHIPPED:
        for name in ("config.json", "README.md"):
            assert f"idbf_lr/shipped_policies/{folder}/{name}" in names, (folder, name)
        weights = (
            "base_policy/model.safetensors" if folder.endswith("filtered_reference") else "model.safetensors"
        )
        assert f"idbf_lr/shipped_policies/{folder}/{weights}" in names
    assert "lerobot_policy_idbf/__init__.py" in names
