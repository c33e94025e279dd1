"""Synthetic lateral trajectories shared by the personalization tests.

Built independently of the scenario code on purpose: the tests check the library against
this construction, not against itself.
"""

from __future__ import annotations

import numpy as np

TS = 0.02


def raised_cosine_offset(magnitude_m, ramp_s=2.0, hold_s=3.0, pause_s=5.0, ts=TS):
    """The scenario's case shape: raised-cosine ramp out, hold, ramp back, pause."""
    t = np.arange(0.0, 2 * ramp_s + hold_s + pause_s, ts)
    y = np.zeros_like(t)
    up = t < ramp_s
    y[up] = 0.5 * (1 - np.cos(np.pi * t[up] / ramp_s))
    y[(t >= ramp_s) & (t < ramp_s + hold_s)] = 1.0
    down = (t >= ramp_s + hold_s) & (t < 2 * ramp_s + hold_s)
    y[down] = 0.5 * (1 + np.cos(np.pi * (t[down] - ramp_s - hold_s) / ramp_s))
    return magnitude_m * y


def ou_noise(n, sd_m, correlation_s, rng, ts=TS):
    """A stationary Ornstein-Uhlenbeck sequence of standard deviation ``sd_m``."""
    k = np.exp(-ts / correlation_s)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sd_m)
    shocks = rng.normal(0.0, sd_m * np.sqrt(1 - k * k), n)
    for i in range(1, n):
        x[i] = k * x[i - 1] + shocks[i]
    return x
