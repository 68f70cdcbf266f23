"""An action delay line with exact timing: what goes in at time t comes out at t + L, to the nanosecond and
below, whatever the physics step.

Times are :class:`fractions.Fraction` seconds, so a delay of 10 ms on reach's 1/60 s physics step stays
10 ms: the simulation loop asks :meth:`DelayLine.next_arrival` where inside a physics step the output
changes and splits the step there (``asap_robotics.sim2sim.loop``), instead of rounding the delay to whole
steps.
"""

from __future__ import annotations

import math
from collections import deque
from fractions import Fraction

import numpy as np

MAX_DENOMINATOR = 1_000_000
"""Timesteps and delays are read as fractions with denominators up to this (1/60 s stays 1/60 s)."""


def exact_seconds(seconds: float) -> Fraction:
    """``seconds`` as the nearest fraction with a denominator up to :data:`MAX_DENOMINATOR` (1/60 -> 1/60)."""
    return Fraction(seconds).limit_denominator(MAX_DENOMINATOR)


def latency_seconds(latency_ms: float) -> Fraction:
    """A latency given in milliseconds as exact seconds; a one-line error for a negative or non-finite one."""
    if not (math.isfinite(latency_ms) and latency_ms >= 0.0):
        raise ValueError(f"--latency-ms must be a finite number ≥ 0, got {latency_ms}")
    return exact_seconds(latency_ms) / 1000


class DelayLine:
    """Values pushed at time t are the output from t + ``delay`` on; before the first arrives, ``initial``."""

    def __init__(self, delay: Fraction, initial: np.ndarray) -> None:
        if delay < 0:
            raise ValueError(f"a delay must be ≥ 0, got {float(delay)} s")
        self.delay = delay
        self._pending: deque[tuple[Fraction, np.ndarray]] = deque()
        self._output = np.array(initial, dtype=np.float64)

    def push(self, time: Fraction, value: np.ndarray) -> None:
        """Send ``value`` at ``time`` (not before the last value sent)."""
        arrival = time + self.delay
        if self._pending and arrival < self._pending[-1][0]:
            raise ValueError(f"values must be pushed in time order: {float(time)} s after a later one")
        self._pending.append((arrival, np.array(value, dtype=np.float64)))

    def output(self, time: Fraction) -> np.ndarray:
        """What arrived last at or before ``time`` (times must not go backwards between calls)."""
        while self._pending and self._pending[0][0] <= time:
            self._output = self._pending.popleft()[1]
        return self._output

    def next_arrival(self, after: Fraction) -> Fraction | None:
        """The first time later than ``after`` at which the output changes, or None if nothing is pending."""
        for arrival, _ in self._pending:
            if arrival > after:
                return arrival
        return None
