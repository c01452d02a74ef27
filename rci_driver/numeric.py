"""Small numerics shared across layers: the first-order low-pass gains and latency percentiles.

A bottom module: numpy only, nothing of rci_driver. The two low-pass gains below discretise the
same continuous first-order lag 1 / (1 + s/w), w = 2 pi f, but not the same way, and the
difference is deliberate:

- `lowpass_gain` is the backward-Euler form k/(k+1), k = w dt: the filter the vendor's client
  (as libfranka) applies to commands before sending them. The command shaping reproduces it so
  that a stream is smoothed exactly as with the vendor's client (test_shaping checks the
  formula).
- `lag_gain` is the exact (step-invariant) form 1 - exp(-w dt): the simulator models the
  controller's command filters and its torque sensor as a continuous lag sampled every cycle,
  and this form matches that lag's step response at every sample, for any dt.

Both run y += gain (x - y) per cycle and agree to first order in w dt; the backward-Euler gain
is smaller (at 100 Hz and 1 ms 0.386 against 0.467, an exact lag of about 78 Hz). 1000 Hz means
"no filtering" in both, as the RCI protocol defines the filter commands.
"""

from __future__ import annotations

import math

import numpy as np

LOWPASS_OFF_HZ = 1000.0  # a cut-off at or above this is "filter off" (the RCI convention)
LATENCY_QUANTILES = (50.0, 99.0, 99.9)  # the percentiles every latency report shows


def lowpass_gain(cutoff_hz: float, dt: float) -> float | None:
    """The vendor client's per-sample gain k/(k+1), k = 2 pi f dt; None when off."""
    if cutoff_hz >= LOWPASS_OFF_HZ:
        return None
    k = 2.0 * math.pi * cutoff_hz * dt
    return k / (k + 1.0)


def lag_gain(cutoff_hz: float, dt: float) -> float:
    """A continuous first-order lag's exact per-sample gain 1 - exp(-2 pi f dt); 1.0 when off
    (the output is the input), 0.0 for a cut-off <= 0 (the output holds)."""
    if cutoff_hz >= LOWPASS_OFF_HZ:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * max(cutoff_hz, 0.0) * dt)


def gain_over(gain: float, cycles: int) -> float:
    """The per-sample `gain` applied over `cycles` samples of an unchanged input."""
    return 1.0 - (1.0 - gain) ** cycles


def ramp_weights(gain: float, cycles: int) -> tuple[float, float, float]:
    """(w_y, w_r, w_d): the low-pass y after `cycles` samples whose input moved linearly from r
    to r + d is w_y y + w_r r + w_d d. Through samples that were never seen (lost states) a
    moving input then stays as smooth as without them; with gain_over's constant input the
    filter's lag jumps there, which reads as an acceleration and jerk spike."""
    a = 1.0 - gain
    ak = a**cycles
    k = cycles
    # sum over j = 1..k of j a^(k-j), in closed form (k may be large)
    s = k * (1.0 - ak) / gain - a * (1.0 - k * a ** (k - 1) + (k - 1) * ak) / (gain * gain)
    return ak, 1.0 - ak, gain * s / k


def latency_percentiles(samples) -> tuple[float, float, float, float]:
    """(p50, p99, p99.9, max) of `samples`, in their unit; all 0.0 when there are none.
    Not for a 1 kHz cycle: it sorts a copy."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        return 0.0, 0.0, 0.0, 0.0
    p50, p99, p999 = (float(p) for p in np.percentile(a, LATENCY_QUANTILES))
    return p50, p99, p999, float(a.max())


def records_copy(dtype: np.dtype, *chunks) -> np.ndarray:
    """Records of `dtype` copied out of `chunks` (buffers or contiguous record arrays), joined,
    through bytes: numpy copies records of a nested dtype field by field (30 µs for one loop log
    record here, through bytes 1.5 µs), in np.array(copy=True) and np.concatenate alike."""
    joined = bytearray().join(c.view(np.uint8) if isinstance(c, np.ndarray) else c
                              for c in chunks)
    return np.frombuffer(joined, dtype)
