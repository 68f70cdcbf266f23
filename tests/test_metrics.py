"""The evaluation metrics against closed forms and an independent DFT."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from asap_robotics.metrics import (
    action_deltas,
    episode_return,
    high_frequency_share,
    jerk,
    smoothness,
    torque_rate,
)


def sinusoid(amplitude: float, frequency: float, num_steps: int, phase: float = 0.3) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * frequency * np.arange(num_steps) + phase)


def smoothness_by_direct_dft(series: np.ndarray, fs: float = 1.0) -> float:
    """The spec's Sm of one series, written as an explicit DFT sum (no numpy FFT)."""
    num_steps = len(series)
    total = 0.0
    for k in range(num_steps // 2):
        real = sum(series[n] * math.cos(2 * math.pi * k * n / num_steps) for n in range(num_steps))
        imag = sum(series[n] * math.sin(2 * math.pi * k * n / num_steps) for n in range(num_steps))
        total += (k * fs / num_steps) * math.hypot(real, imag)
    return 2.0 / (num_steps * fs) * total


@pytest.mark.parametrize("cycles", [10, 26, 63])
def test_sinusoid_on_a_bin_gives_amplitude_times_frequency(cycles: int) -> None:
    num_steps, amplitude = 200, 2.0
    frequency = cycles / num_steps  # cycles per step, exactly FFT bin `cycles`
    # On a bin the spectrum is one line of height A·T/2, so Sm = 2/T · f · A·T/2 = A·f up to rounding.
    assert smoothness(sinusoid(amplitude, frequency, num_steps)[:, None]) == pytest.approx(
        amplitude * frequency, abs=1e-9
    )


def test_sinusoid_off_a_bin_leaks_into_higher_frequencies() -> None:
    """Off a bin, the raw (unwindowed) spectrum leaks: the spec's Sm then exceeds A·f, and by a lot.

    10.5 cycles in 200 steps gives ≈ 0.41 instead of A·f = 0.105 (stated tolerance: exact agreement with a
    direct DFT evaluation of the same formula, 1e-9; and strictly above A·f).
    """
    num_steps, amplitude, frequency = 200, 2.0, 10.5 / 200
    series = sinusoid(amplitude, frequency, num_steps)
    value = smoothness(series[:, None])
    assert value == pytest.approx(smoothness_by_direct_dft(series), abs=1e-9)
    assert value > amplitude * frequency
    assert value == pytest.approx(0.4136, abs=1e-3)


def test_constant_actions_have_zero_smoothness() -> None:
    assert smoothness(np.full((50, 3), 0.7)) == pytest.approx(0.0, abs=1e-12)


def test_smoothness_is_the_mean_over_action_dims_and_takes_tensors() -> None:
    num_steps = 100
    actions = np.stack(
        [sinusoid(1.0, 5 / num_steps, num_steps), sinusoid(3.0, 20 / num_steps, num_steps)], -1
    )
    expected = (1.0 * 0.05 + 3.0 * 0.2) / 2
    assert smoothness(actions) == pytest.approx(expected, abs=1e-9)
    assert smoothness(torch.tensor(actions, dtype=torch.float32)) == pytest.approx(expected, abs=1e-5)
    # fs multiplies the frequencies and divides the normalization: Sm does not depend on it
    assert smoothness(actions, fs=60.0) == pytest.approx(expected, rel=1e-9)


def test_action_deltas_by_hand() -> None:
    actions = torch.tensor([[0.0, 1.0], [0.5, -1.0], [0.25, -1.0]])
    np.testing.assert_allclose(action_deltas(actions), [[0.5, 2.0], [0.25, 0.0]])
    assert action_deltas(np.zeros((7, 4))).shape == (6, 4)


def test_episode_return_is_the_undiscounted_sum() -> None:
    assert episode_return(np.array([1.0, -0.5, 2.25])) == pytest.approx(2.75)
    assert episode_return(torch.tensor([[0.1], [0.2], [0.3]])) == pytest.approx(0.6, rel=1e-6)


def test_torque_rate_is_the_total_variation_per_second() -> None:
    dt = 0.005
    ramp = np.stack(
        [np.arange(11) * 2.0, np.zeros(11)], -1
    )  # 2 N·m per step on one joint, still on the other
    assert torque_rate(ramp, dt) == pytest.approx((2.0 / dt + 0.0) / 2)
    step = np.array([0.0, 0.0, 10.0, 10.0, 10.0])[:, None]  # one jump of 10 N·m in 4 steps of 5 ms
    assert torque_rate(step, dt) == pytest.approx(10.0 / (4 * dt))
    assert math.isnan(torque_rate(np.zeros((1, 3)), dt))


def test_jerk_of_a_cubic_is_its_third_derivative() -> None:
    dt = 0.01
    t = np.arange(50) * dt
    velocity = 3 * 0.5 * t**2  # q = 0.5 t³: q̇ = 1.5 t², jerk 3 rad/s³ everywhere
    assert jerk(velocity[:, None], dt) == pytest.approx(3.0, rel=1e-9)
    assert jerk(np.full((10, 2), 4.0), dt) == pytest.approx(0.0)
    assert math.isnan(jerk(np.zeros((2, 1)), dt))


@pytest.mark.parametrize("num_steps", [250, 251])
def test_high_frequency_share_splits_the_power_at_the_cutoff(num_steps: int) -> None:
    fs = 50.0
    t = np.arange(num_steps) / fs
    slow, fast = np.sin(2 * np.pi * 2.0 * t), 0.5 * np.sin(2 * np.pi * 10.0 * t)  # 2 Hz and 10 Hz
    # powers ∝ amplitude²: 1 and 0.25, so 0.2 of the power is above 5 Hz (off-bin leakage: within 1e-3)
    share = high_frequency_share((slow + fast + 3.0)[:, None], fs, cutoff_hz=5.0)
    assert share == pytest.approx(0.25 / 1.25, abs=1e-3)
    assert high_frequency_share(slow[:, None], fs, 5.0) == pytest.approx(0.0, abs=1e-3)
    assert high_frequency_share(np.full((num_steps, 2), 0.7), fs, 5.0) == 0.0
    pooled = high_frequency_share(np.stack([slow, fast], -1), fs, 5.0)  # a dim that moves more weighs more
    assert pooled == pytest.approx(0.2, abs=1e-3)


def test_high_frequency_share_refuses_a_cutoff_past_nyquist() -> None:
    with pytest.raises(
        ValueError, match=r"cutoff 30 Hz must lie between 0 and the Nyquist frequency 25.0 Hz"
    ):
        high_frequency_share(np.zeros((10, 1)), fs=50.0, cutoff_hz=30)
