"""The demo of the shipped policies: its table, recording and barrier field, and a missing checkpoint."""

from __future__ import annotations

import pytest


def test_demo_writes_table_recording_and_field(tiny_idbf_checkpoint, tmp_path):
    import rerun as rr

    from idbf_lr.demo import run_demo

    outputs = run_demo("nav", episodes=2, output_dir=tmp_path, idbf_path=tiny_idbf_checkpoint)
    assert "| nav | pi_ref | iDBF |" in outputs["table"]
    assert (tmp_path / "barrier_field_nav.png").exists()
    recording = rr.dataframe.load_recording(str(tmp_path / "demo_nav.rrd"))
    paths = {column.entity_path for column in recording.schema().component_columns()}
    for method in ("pi_ref", "iDBF"):  # both methods, every episode, side by side in the world
        assert {f"/world/{method}/episode_{k}/robot" for k in (0, 1)} <= paths
        assert {f"/episodes/{method}/episode_{k}/camera" for k in (0, 1)} <= paths
    assert {"/world/barrier_field/heat", "/barrier/b0", "/episodes/iDBF/episode_1/barrier/B"} <= paths


def test_demo_without_shipped_policies_names_the_missing_checkpoint(monkeypatch, tmp_path):
    import idbf_lr.policies.shipped as shipped

    monkeypatch.setattr(shipped, "SHIPPED_POLICIES", tmp_path)
    with pytest.raises(FileNotFoundError, match="no shipped idbf checkpoint for 'driving'"):
        shipped.shipped_checkpoint("driving", "idbf")
