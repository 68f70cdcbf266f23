"""Evaluation metrics of a policy's episodes: action smoothness (the ASAP paper's *sm*), |Δa|, return, and
what a robot's drives feel: torque rate, joint jerk, the share of action power at high frequencies."""

from __future__ import annotations

import numpy as np
import torch

ArrayLike = np.ndarray | torch.Tensor


def _as_time_by_dim(values: ArrayLike) -> np.ndarray:
    """``values`` as a float64 (T, d) numpy array; a 1-D series is one dim."""
    array = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    array = array.astype(np.float64)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise ValueError(f"expected a (T, d) array of actions, got shape {array.shape}")
    return array


def smoothness(actions: ArrayLike, fs: float = 1.0) -> float:
    """Smoothness *sm* of one episode's actions: mean frequency-weighted FFT amplitude (lower is smoother).

    For the (T, d) actions, per action dim j::

        Y_j  = |FFT(a_{·, j})|[: T//2]                  raw amplitudes of the first T//2 bins
        f    = fftfreq(T, 1/fs)[: T//2]                 their frequencies (cycles per step for fs = 1)
        Sm_j = 2 / (T·fs) · Σ_k f_k · Y_j,k

    and *sm* = mean_j Sm_j. The fs in f cancels the 1/fs of the prefactor, so *sm* does not depend on fs
    (the paper uses fs = 1.0): it is amplitude × cycles per step. A sinusoid of amplitude A at f cycles per
    step gives exactly A·f when f is an FFT bin k/T; off a bin the unwindowed spectrum leaks into every
    bin and *sm* comes out larger (10.5 cycles in 200 steps: ≈ 3.9·A·f). A constant gives 0.

    Args:
        actions: (T, d) actions of one episode (numpy array or torch tensor); a 1-D series counts as d = 1.
        fs: sampling frequency.
    """
    series = _as_time_by_dim(actions)
    num_steps = series.shape[0]
    amplitudes = np.abs(np.fft.fft(series, axis=0))[: num_steps // 2]
    frequencies = np.fft.fftfreq(num_steps, d=1.0 / fs)[: num_steps // 2]
    per_dim = 2.0 / (num_steps * fs) * (frequencies[:, None] * amplitudes).sum(axis=0)
    return float(per_dim.mean())


def action_deltas(actions: ArrayLike) -> np.ndarray:
    """|a_{t+1} − a_t| per step and action dim: a (T−1, d) array (the paper's Fig. 3 plots one dim of it)."""
    return np.abs(np.diff(_as_time_by_dim(actions), axis=0))


def episode_return(rewards: ArrayLike) -> float:
    """Undiscounted return Σ_t r_t of one episode, rewards exactly as the env gives them."""
    array = rewards.detach().cpu().numpy() if isinstance(rewards, torch.Tensor) else np.asarray(rewards)
    return float(array.astype(np.float64).sum())


def torque_rate(torques: ArrayLike, dt: float) -> float:
    """Mean |dτ/dt| (N·m/s) of a (T, n) series of joint torques sampled every ``dt`` seconds, over time and
    joints: Σ|τ_{k+1} − τ_k| / ((T − 1)·dt) per joint, i.e. the torque's total variation per second.

    A step of the torque counts in full however fine the sampling; a series of fewer than two samples
    gives NaN.
    """
    series = _as_time_by_dim(torques)
    if series.shape[0] < 2:
        return float("nan")
    return float(np.abs(np.diff(series, axis=0)).mean() / dt)


def jerk(velocities: ArrayLike, dt: float) -> float:
    """Mean |d³q/dt³| (rad/s³, m/s³ for prismatic joints) of a (T, n) series of joint velocities sampled every
    ``dt`` seconds, over time and joints: the second difference of q̇ over dt² (velocities, not positions,
    so that one difference less amplifies rounding). Fewer than three samples give NaN."""
    series = _as_time_by_dim(velocities)
    if series.shape[0] < 3:
        return float("nan")
    return float(np.abs(np.diff(series, n=2, axis=0)).mean() / dt**2)


def high_frequency_share(actions: ArrayLike, fs: float, cutoff_hz: float) -> float:
    """The share of the actions' power above ``cutoff_hz``, for (T, d) actions sampled at ``fs`` Hz.

    Per dim, the mean is removed (a constant offset is no motion) and the one-sided power spectrum taken
    (|rfft|², doubled except at 0 and at the Nyquist bin, so that it sums to the signal's energy); the
    share is Σ_dims Σ_{f > cutoff} P / Σ_dims Σ_f P, pooled over dims so that a dim that hardly moves
    weighs little. 0 for constant actions (up to rounding); in [0, 1].
    """
    if not (0.0 < cutoff_hz < fs / 2):
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs / 2} Hz")
    series = _as_time_by_dim(actions)
    num_steps = series.shape[0]
    centered = series - series.mean(axis=0)
    if np.abs(centered).max(initial=0.0) <= 1e-12 * max(1.0, np.abs(series).max(initial=0.0)):
        return 0.0  # constant: what is left of the mean is rounding, whose spectrum means nothing
    power = np.abs(np.fft.rfft(centered, axis=0)) ** 2
    power[1 : (num_steps + 1) // 2] *= 2.0  # the bins mirrored by the negative frequencies
    frequencies = np.fft.rfftfreq(num_steps, d=1.0 / fs)
    return float(power[frequencies > cutoff_hz].sum() / power.sum())
