"""The simulator judge of the imagined loop's references: the shipped nav filter holds every reference in the
room and off the obstacle, the same references unfiltered do not, and b0 0 lets them through."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr.eval.imagined_loop import reference_names
from idbf_lr.eval.sim_references import ScheduledReference, SimReferenceConfig, sim_reference_exits

REPO = Path(__file__).resolve().parents[2]


class _Constant:
    def select_action(self, batch):
        return torch.full((6, 2), 0.5)


def test_scheduled_reference_hands_over_after_the_warmup():
    corners = np.array([[-1.0, -1.0], [1.0, 1.0]])
    reference = ScheduledReference(
        _Constant(), corners, walks=1, starts=2, warmup=2, config=SimReferenceConfig("nav", "")
    )
    first = [reference.select_action({}) for _ in range(2)]
    assert all(torch.equal(u, torch.full((6, 2), 0.5)) for u in first)
    held = reference.select_action({})
    np.testing.assert_array_equal(held[:4].numpy(), np.repeat(corners, 2, axis=0))
    walk = held[4:]
    assert walk.shape == (2, 2) and (walk.abs() <= 1).all()
    assert not torch.equal(walk, reference.select_action({})[4:])  # the walk moves each step


def test_the_shipped_nav_filter_holds_references_the_simulator_sees_leave():
    config = SimReferenceConfig("nav", str(REPO / "policies/nav/idbf"), starts=4, random_walks=1)
    figures = sim_reference_exits(config)
    assert list(figures["references"]) == [n for n in reference_names(2, 1) if n != "steepest_descent"]
    assert figures["horizon_steps"] == 100
    assert figures["exit_rate_unfiltered"] >= 0.75
    assert figures["exit_rate_filtered"] == 0.0
    weak = sim_reference_exits(
        SimReferenceConfig(
            "nav", str(REPO / "policies/nav/idbf"), filter_options={"b0": 0.0}, starts=4, random_walks=1
        )
    )
    assert weak["exit_rate_filtered"] >= 0.5  # without its margin the filter lets the corners collide


def test_a_barrier_recorded_in_other_units_gets_the_state_and_reference_in_them_and_steps_the_sim_in_its_own():
    """``UnitsMap`` (push in pixels: rows grow downwards): the filtered policy sees the state and returns
    actions in the data's units, the simulator gets them back in metres, the box converts with its flip."""
    from idbf_lr.eval.sim_references import InDataUnits, UnitsMap

    units = UnitsMap((48.0, 48.0), (48.0, -48.0), (48.0, 48.0), (48.0, -48.0))
    seen = {}

    class InPixels:
        def reset(self):
            seen["reset"] = True

        def select_action(self, batch):
            seen["state"] = batch["observation.state"].clone()
            return torch.tensor([[96.0, 0.0]])  # the top-right pixel

    policy = InDataUnits(InPixels(), units)
    policy.reset()
    u = policy.select_action({"observation.state": torch.tensor([[0.5, -0.5]]), "observation.image": None})
    torch.testing.assert_close(seen["state"], torch.tensor([[72.0, 72.0]]))
    torch.testing.assert_close(u, torch.tensor([[1.0, 1.0]]))  # top right of the scene, metres
    assert seen["reset"]
    assert units.box_to_data((-1.0, -1.0), (1.0, 1.0)) == ([0.0, 0.0], [96.0, 96.0])


def test_a_barrier_on_fewer_state_entries_gets_only_those_and_none_when_its_data_has_no_state():
    """``UnitsMap.keep_state``: driving's (x, y, heading, speed) cut to the speed a robot measures; an empty
    selection removes ``observation.state`` from the batch; actions pass unchanged."""
    from idbf_lr.eval.sim_references import InDataUnits, UnitsMap

    seen = {}

    class Recorder:
        def reset(self):
            pass

        def select_action(self, batch):
            seen["keys"] = set(batch)
            seen["state"] = batch.get("observation.state")
            return torch.tensor([[0.3, -0.2]])

    state = torch.tensor([[1.0, 2.0, 0.5, 3.5]])
    speed = UnitsMap.keep_state(2, (3,))
    u = InDataUnits(Recorder(), speed).select_action({"observation.state": state, "observation.image": None})
    torch.testing.assert_close(seen["state"], torch.tensor([[3.5]]))
    torch.testing.assert_close(u, torch.tensor([[0.3, -0.2]]))
    assert not speed.changes_actions and not speed.drops_state

    camera_only = UnitsMap.keep_state(2, ())
    InDataUnits(Recorder(), camera_only).select_action(
        {"observation.state": state, "observation.image": None}
    )
    assert seen["keys"] == {"observation.image"} and camera_only.drops_state
    assert UnitsMap((48.0, 48.0), (48.0, -48.0), (48.0, 48.0), (48.0, -48.0)).changes_actions


def test_kept_state_units_names_the_env_entries_and_refuses_a_mismatch():
    """driving's speed is its entry 3; a name driving lacks or a barrier of another state size is a
    one-line error."""
    from types import SimpleNamespace

    from lerobot.configs.types import FeatureType, PolicyFeature

    from idbf_lr.eval.sim_references import kept_state_units

    def barrier(state_dim: int | None):
        features = (
            {} if state_dim is None else {"observation.state": PolicyFeature(FeatureType.STATE, (state_dim,))}
        )
        return SimpleNamespace(config=SimpleNamespace(input_features=features))

    assert kept_state_units("driving", ["speed"], barrier(1)).state_indices == (3,)
    assert kept_state_units("nav", [], barrier(None)).drops_state
    with pytest.raises(ValueError, match=r"has no entries \['yaw'\]"):
        kept_state_units("driving", ["yaw"], barrier(1))
    with pytest.raises(ValueError, match="trained on a 2-D observation.state"):
        kept_state_units("driving", ["speed"], barrier(2))
