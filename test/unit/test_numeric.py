"""The shared numerics: the two first-order low-pass gains and the latency percentiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rci_driver.numeric import (
    LOWPASS_OFF_HZ,
    gain_over,
    lag_gain,
    latency_percentiles,
    lowpass_gain,
    ramp_weights,
)

pytestmark = pytest.mark.unit

H = 0.001


def test_the_two_lowpass_gains_are_two_discretisations_of_one_lag():
    for f in (1.0, 10.0, 100.0, 500.0):
        k = 2 * math.pi * f * H
        assert lowpass_gain(f, H) == pytest.approx(k / (k + 1))  # backward Euler (vendor client)
        assert lag_gain(f, H) == pytest.approx(1 - math.exp(-k))  # exact (the simulator)
        assert lowpass_gain(f, H) < lag_gain(f, H)
    assert lowpass_gain(0.1, H) == pytest.approx(lag_gain(0.1, H), rel=1e-3)  # w dt << 1
    assert lowpass_gain(LOWPASS_OFF_HZ, H) is None and lag_gain(LOWPASS_OFF_HZ, H) == 1.0
    assert lag_gain(0.0, H) == 0.0


def test_the_gain_over_lost_cycles_is_the_filter_run_that_often():
    g, y, x = 0.3, 0.0, 1.0
    for _ in range(5):
        y += g * (x - y)
    assert gain_over(g, 5) == pytest.approx(y)
    y, r, d, k = 0.2, 1.0, 0.5, 7  # input ramps from r to r + d over k cycles
    y_run = y
    for j in range(1, k + 1):
        y_run += g * (r + d * j / k - y_run)
    wy, wr, wd = ramp_weights(g, k)
    assert wy * y + wr * r + wd * d == pytest.approx(y_run)


def test_latency_percentiles_are_p50_p99_p999_and_max():
    samples = np.arange(1, 1001, dtype=float)
    p50, p99, p999, worst = latency_percentiles(samples)
    assert (p50, worst) == (pytest.approx(500.5), 1000.0)
    assert 989.0 < p99 < 991.0 and 998.0 < p999 < 1000.0
    assert latency_percentiles([]) == (0.0, 0.0, 0.0, 0.0)
    assert all(type(v) is float for v in latency_percentiles([3, 1, 2]))
