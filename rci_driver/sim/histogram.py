"""The cycle's timing histograms (compute time, wake-up latency, send interval): percentiles at
1 kHz without sorting arrays in the cycle."""

from __future__ import annotations

import numpy as np

_HIST_US = 5000  # 1 us bins up to 5 ms (+ an overflow bin)


class Histogram:
    """Microsecond histogram with cheap percentiles (the cycle must not sort arrays)."""

    def __init__(self) -> None:
        self.bins = [0] * (_HIST_US + 1)  # a list: += 1 on a Python int, not a numpy scalar
        self.max = 0.0
        self.count = 0

    def add(self, seconds: float) -> None:
        us = seconds * 1e6
        self.bins[min(max(int(us), 0), _HIST_US)] += 1
        self.count += 1
        if us > self.max:
            self.max = us

    def reset(self) -> None:
        self.bins = [0] * (_HIST_US + 1)
        self.max = 0.0
        self.count = 0

    def summary(self) -> dict:
        if not self.count:
            return {"count": 0}
        bins = np.array(self.bins)
        cum = np.cumsum(bins)
        out = {"count": int(self.count), "max": round(self.max, 1)}
        for name, p in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999)):
            out[name] = int(np.searchsorted(cum, p * self.count))
        out["over_2ms"] = int(bins[2000:].sum())
        return out
