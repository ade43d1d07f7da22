"""One held-out split: what `idbf-lr train --hold-out` leaves out is exactly what the evaluations score."""

from __future__ import annotations

import json

import pytest

from idbf_lr.splits import split_episodes
from idbf_lr.train import training_episodes


@pytest.mark.parametrize("num_episodes", [25, 45, 65])
def test_training_and_evaluation_use_the_same_split(num_episodes, tmp_path):
    # 25, 45 and 65 episodes at 10 % are where round() and ceil() disagree (2.5, 4.5, 6.5).
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"total_episodes": num_episodes}))
    train, held_out = split_episodes(num_episodes)
    assert training_episodes(tmp_path) == train
    assert not set(train) & set(held_out)
    assert sorted(train + held_out) == list(range(num_episodes))
    assert held_out == list(range(num_episodes - round(0.1 * num_episodes), num_episodes))


def test_split_bounds():
    assert split_episodes(100) == (list(range(90)), list(range(90, 100)))
    assert split_episodes(3) == ([0, 1], [2])
    assert split_episodes(5, 1.0) == ([], [0, 1, 2, 3, 4])  # a separately collected test set
    with pytest.raises(ValueError, match="at least 2 episodes"):
        split_episodes(1)
    with pytest.raises(ValueError, match="holdout_fraction"):
        split_episodes(10, 0.0)
