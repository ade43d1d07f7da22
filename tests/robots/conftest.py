"""A fake clock for the simulated robots (and LeRobot's record loop): time moves only when a test moves it."""

from __future__ import annotations

import pytest


class FakeClock:
    """A clock a test advances: ``clock()`` gives the time (s), then moves it on by ``tick`` s.

    Attributes:
        now: the time the next call gives (s).
        tick: how far each call moves the time on (s); 0: only ``advance`` moves it.
        calls: how many times it was read.
    """

    def __init__(self, start: float = 0.0, tick: float = 0.0) -> None:
        if tick < 0:
            raise ValueError(f"FakeClock.tick must be >= 0 s, got {tick}")
        self.now, self.tick, self.calls = float(start), float(tick), 0

    def __call__(self) -> float:
        """The time (s); moves it on by ``tick`` afterwards."""
        t = self.now
        self.now += self.tick
        self.calls += 1
        return t

    def advance(self, seconds: float) -> None:
        """Move the time on by ``seconds`` (s, >= 0): what a sleep or a stall of that long would do."""
        if seconds < 0:
            raise ValueError(f"a clock never goes back: advance({seconds}) s")
        self.now += float(seconds)


@pytest.fixture
def clock() -> FakeClock:
    """A fake clock at 0 s that moves only on ``advance``."""
    return FakeClock()
