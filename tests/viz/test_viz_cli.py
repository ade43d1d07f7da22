"""`idbf-lr viz` (a given checkpoint, recording saved to an .rrd) and `idbf-lr demo` (the shipped policies)
through the command: the files each writes, the recording's entities read back with Rerun, the printed JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from idbf_lr.cli import main

NAV_EVAL_STEPS = 250  # get_env_spec("nav").eval_episode_steps: the demo's episode length


def _entity_paths(path: Path) -> set[str]:
    import rerun as rr

    recording = rr.dataframe.load_recording(str(path))
    return {column.entity_path for column in recording.schema().component_columns()}


def _scalars(path: Path, entity: str) -> tuple[list[int], list[float]]:
    """(steps, values) where ``entity`` logged a scalar."""
    import rerun as rr

    view = rr.dataframe.load_recording(str(path)).view(index="step", contents=entity)
    table = view.select().read_all().to_pydict()
    rows = [(t, v[0]) for t, v in zip(table["step"], table[f"{entity}:Scalars:scalars"], strict=True) if v]
    return [t for t, _ in rows], [v for _, v in rows]


def _last_json(out: str) -> dict:
    """The JSON object a command prints last (after any table)."""
    return json.loads(out[out.index("{\n") :])


def test_viz_saves_an_rrd_of_the_given_checkpoint_with_every_episode(tiny_idbf_checkpoint, tmp_path, capsys):
    main(
        [
            "viz",
            "--env",
            "nav",
            "--idbf",
            str(tiny_idbf_checkpoint),
            "--rerun",
            "save",
            "--episodes",
            "2",
            "--output-dir",
            str(tmp_path),
        ]
    )
    outputs = json.loads(capsys.readouterr().out)  # stdout is the JSON alone (LeRobot's prints go to stderr)
    rrd = tmp_path / "demo_nav.rrd"
    assert outputs["rrd"] == str(rrd) and rrd.stat().st_size > 10_000
    assert "| nav | pi_ref | iDBF |" in outputs["table"] and outputs["seconds"] > 0
    assert Path(outputs["barrier_field_png"]).stat().st_size > 1_000
    assert (tmp_path / "table_nav.md").read_text().strip() == outputs["table"].strip()

    paths = _entity_paths(rrd)
    for method in ("pi_ref", "iDBF"):
        assert {f"/world/{method}/episode_{k}/robot" for k in (0, 1)} <= paths
        assert {f"/episodes/{method}/episode_{k}/camera" for k in (0, 1)} <= paths
    assert "/world/iDBF/episode_2/robot" not in paths  # --episodes 2: two episodes, no more
    assert {"/world/barrier_field/heat", "/barrier_field", "/episodes/iDBF/episode_1/barrier/B"} <= paths
    steps, barrier = _scalars(rrd, "/episodes/iDBF/episode_0/barrier/B")
    assert steps == list(range(NAV_EVAL_STEPS)) and np.isfinite(barrier).all()
    _, margin = _scalars(rrd, "/barrier/b0")
    assert margin and set(margin) == {0.0}  # the tiny checkpoint's filter_margin, not the shipped 0.1


def test_demo_cli_writes_table_recording_and_field_of_the_shipped_policies(tmp_path, capsys):
    main(["demo", "--env", "nav", "--episodes", "1", "--seed", "3", "--output-dir", str(tmp_path)])
    out = capsys.readouterr().out
    table = out[: out.index("{\n")].strip()
    outputs = _last_json(out)
    assert table.startswith("| nav | pi_ref | iDBF |") and "collision rate (%)" in table
    assert "table" not in outputs  # printed once, as the table above the JSON
    assert (tmp_path / "table_nav.md").read_text().strip() == table
    assert outputs["rrd"] == str(tmp_path / "demo_nav.rrd")
    assert outputs["barrier_field_png"] == str(tmp_path / "barrier_field_nav.png")

    import matplotlib.image as mpimg

    picture = mpimg.imread(tmp_path / "barrier_field_nav.png")
    assert picture.ndim == 3 and min(picture.shape[:2]) > 100 and picture[..., :3].std() > 0.05
    paths = _entity_paths(tmp_path / "demo_nav.rrd")
    assert {"/world/pi_ref/episode_0/robot", "/world/iDBF/episode_0/robot"} <= paths
    assert {"/episodes/iDBF/episode_0/barrier/B", "/world/barrier_field/heat"} <= paths
    _, margin = _scalars(tmp_path / "demo_nav.rrd", "/barrier/b0")
    assert margin and np.allclose(margin, 0.1)  # the shipped nav iDBF's filter_margin
