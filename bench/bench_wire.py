"""Encode/decode cost of the 1 kHz packets, against the issue's target of 10 µs per call.

Baseline in the same run: a plain `struct.unpack` of every double (what a naive decoder does).
"""

from __future__ import annotations

import struct
import time

import numpy as np

from rci_driver import protocol as wire

TARGET_US = 10.0


def _timeit(fn, n: int = 50_000) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out / 1000.0


def _row(name: str, us: np.ndarray) -> None:
    p = np.percentile(us, [50, 99, 99.9])
    print(f"{name:<34} p50 {p[0]:6.2f}  p99 {p[1]:6.2f}  p99.9 {p[2]:6.2f}  max {us.max():7.2f} µs"
          f"  {'OK' if p[0] < TARGET_US else 'OVER'} (target {TARGET_US:.0f} µs)")


def main() -> None:
    state = wire.new_state()
    state["q"] = np.linspace(0, 1, 7)
    data = wire.encode(state)
    out = wire.new_state()
    cmd = wire.new_command()
    cmd_data = wire.encode(cmd)
    cmd_out = wire.new_command()
    naive = struct.Struct(">Q" + "d" * 151 + "20B" + "d3B")
    print(f"RobotState {wire.STATE_SIZE} B, RobotCommand {wire.COMMAND_SIZE} B; times per call")
    _row("decode_state into buffer", _timeit(lambda: wire.decode_state(data, out)))
    _row("decode_state (new record)", _timeit(lambda: wire.decode_state(data)))
    _row("encode state (tobytes)", _timeit(lambda: wire.encode(state)))
    _row("decode_command into buffer", _timeit(lambda: wire.decode_command(cmd_data, cmd_out)))
    _row("encode command (tobytes)", _timeit(lambda: wire.encode(cmd)))
    _row("baseline: struct.unpack all fields", _timeit(lambda: naive.unpack(data)))


if __name__ == "__main__":
    main()
