"""Soak: the node moving the simulated arm for --minutes (default 30) with a random fault every
few seconds, each recovered with error_recovery; then the session bag is read back.

Prints a table: faults injected, outcome (named, recovered), the states recorded vs those the
controller sent minus those the faults kept away (nothing lost), and crashes (none). Exit status
1 when a fault was not handled, a state is missing or the node died. `make soak` runs it.

    .venv/bin/python bench/soak.py --minutes 3
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from helpers import ros_env  # noqa: E402

os.environ.update(ros_env())

import numpy as np  # noqa: E402
from fault_support import (  # noqa: E402
    LOSS_THRESHOLD,
    Trigger,
    failed_state,
    make_rig,
    recover,
    reset,
    since,
    status,
    switch,
    wait_for,
)

from rci_driver.recording import bagread  # noqa: E402

PLUGIN = "test_sine"


def _stops_and_recovers(rig, inject, clear=None, words: str = "") -> str:
    since(rig.controller_state)  # only this fault's failure counts
    inject()
    try:
        m = failed_state(rig, PLUGIN, timeout=8.0)
    finally:
        if clear:
            clear()
    if words and words not in m.message:
        raise AssertionError(f"expected {words!r} in {m.message!r}")
    recover(rig, restored=PLUGIN)
    return "named, recovered"


def _goes_on(rig, inject, seconds: float = 0.5) -> str:
    inject()
    time.sleep(seconds)
    s = status(rig)
    if not s["moving"] or s["errors"]:
        raise AssertionError(f"the motion stopped: {s['errors']}")
    return "motion went on"


def faults(rig) -> dict:
    c = rig.sim.control
    return {
        "command burst > threshold": lambda: _stops_and_recovers(
            rig, lambda: c.loss_burst(3 * LOSS_THRESHOLD, direction="command"),
            words="kInstabilityDetection"),
        "state burst < threshold": lambda: _goes_on(
            rig, lambda: c.loss_burst(LOSS_THRESHOLD - 20, direction="state")),
        "tcp dropped": lambda: _goes_on(rig, c.drop_tcp, 1.0),
        "ESTOP": lambda: _stops_and_recovers(rig, lambda: c.estop("ESTOP"), c.release_estop,
                                             "ESTOP held"),
        "GSTOP": lambda: _stops_and_recovers(rig, lambda: c.estop("GSTOP"), c.release_estop,
                                             "GSTOP held"),
        "collision": lambda: _stops_and_recovers(
            rig, lambda: c.set_external_force([0, 0, -400.0, 0, 0, 0]), c.clear_external_force,
            "kCollision"),
        "motors off from outside": lambda: _stops_and_recovers(
            rig, lambda: c.set_motor_power(False), words="motors off"),
        "state stream paused": lambda: _stops_and_recovers(
            rig, lambda: c.pause_stream(0.5), words="no RobotState"),
    }


def run(minutes: float, seed: int) -> int:
    rng = random.Random(seed)
    folder = Path(tempfile.mkdtemp(prefix="rci_soak_"))
    rig = make_rig(recording=folder)
    table: dict = collections.defaultdict(collections.Counter)
    crashed = False
    try:
        reset(rig)
        switch(rig, PLUGIN)
        kinds = faults(rig)
        end = time.monotonic() + minutes * 60.0
        while time.monotonic() < end:
            time.sleep(rng.uniform(1.0, 3.0))
            name = rng.choice(sorted(kinds))
            try:
                table[name][kinds[name]()] += 1
            except Exception as e:  # noqa: BLE001 - counted, then the rig is reset
                table[name][f"NOT HANDLED: {type(e).__name__}: {str(e)[:80]}"] += 1
                rig.sim.control.clear_faults()
                rig.sim.control.release_estop()
                rig.call(Trigger, "error_recovery")
                if not status(rig)["moving"]:  # no reset(): it zeroes the counters used below
                    rig.sim.control.set_motor_power(True)
                    switch(rig, PLUGIN)
            if rig.proc.poll() is not None:
                crashed = True
                break
        rig.call(Trigger, "stop_move")
        wait_for(lambda s: not s["moving"], rig)
        st = status(rig)
    finally:
        rc = rig.stop()
        crashed = crashed or rc != 0
    bag = next(folder.glob("*_rci_driver"))
    ids = np.unique(bagread.loop_cycles(bag)["message_id"])
    span = int(ids[-1] - ids[0] + 1)
    kept_away = st["faults"]["state"]["dropped"] + st["counters"]["states_paused"]
    lost = max(0, span - len(ids) - kept_away)
    print(f"\nsoak: {minutes:g} min, seed {seed}, bag {bag}")
    print(f"{'fault':28} {'injected':>8}  outcome")
    total = bad = 0
    for name in sorted(table):
        for outcome, n in table[name].items():
            print(f"{name:28} {n:8d}  {outcome}")
            total += n
            bad += n if outcome.startswith("NOT HANDLED") else 0
    print(f"\nfaults injected {total}, recovered/handled {total - bad}, not handled {bad}")
    print(f"states sent {span} (ids {ids[0]}..{ids[-1]}), kept away by faults {kept_away}, "
          f"recorded {len(ids)}, lost {lost}")
    print(f"crashes: {'the node exited with ' + str(rc) if crashed else 'none'}")
    return 1 if bad or lost or crashed else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="how long (default 30)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fault sequence")
    a = ap.parse_args()
    return run(a.minutes, a.seed)


if __name__ == "__main__":
    sys.exit(main())
