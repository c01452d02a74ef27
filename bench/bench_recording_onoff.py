"""What recording costs the node's 1 kHz loop: the node against the simulator twice in one run,
recording off then on, joint_states and robot_state at 1 kHz, MoveJoints back and forth for N s
each (bench_node.run_node; this process subscribes to both topics).

Printed side by side: the loop's response time (median over the node's 1000-cycle
link_statistics windows of p50, p99, p99.9, the worst window, the max), the simulated
controller's success rate and missed cycles, the node's CPU; for the recording run the
recorder's throughput while moving (messages/s and bag bytes/s from its diagnostics status,
dropped writes) and the bag's exact per-cycle figures from /rci/loop. Target: p99.9 with
recording on within 10 % of off. With --default-rates the node keeps its own rates (the
typical session: docs/recording.md's disk use per hour).

    .venv/bin/python bench/bench_recording_onoff.py --seconds 60 [--priority 80] [--hog]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
from bench_loop import hog
from bench_node import link_figures, run_node

from rci_driver.recording import bagmeta, bagread
from rci_driver.scheduling import host_steal_s


def merge(runs: list[dict]) -> dict:
    """Rounds of one kind pooled: link windows together, counters summed, rates averaged; the
    last round's recorder status (throughput while moving)."""
    last = runs[-1]
    sims = [r["sim"] for r in runs]
    out = dict(last)
    out["link"] = [m for r in runs for m in r["link"]]
    out["sim"] = {"success": float(np.mean([x["success"] for x in sims])),
                  "missed": sum(x["missed"] for x in sims),
                  "longest": max(x["longest"] for x in sims),
                  "executed": sum(x["executed"] for x in sims)}
    for phase in ("idle", "moving"):
        out[phase] = dict(last[phase])
        for key in ("node_cpu", "js_rate", "rs_rate"):
            out[phase][key] = float(np.mean([r[phase][key] for r in runs]))
    out["moves"] = sum(r["moves"] for r in runs)
    out["failures"] = [f for r in runs for f in r["failures"]]
    return out


def recorder_rates(node: dict) -> dict:
    """Messages/s, bag bytes/s and drops while moving, from the recording status."""
    (t0, a), (t1, b) = node["moving"]["recorder"]
    dt = t1 - t0
    if not a or not b or dt <= 0:
        return {}
    return {"messages/s": (int(b["written"]) - int(a["written"])) / dt,
            "bytes/s": (int(b["bytes"]) - int(a["bytes"])) / dt,
            "dropped": int(b["dropped"]), "queue": int(b["queue"])}


def bag_loop_figures(folder: Path) -> str:
    bags = sorted(folder.iterdir())
    if not bags:
        return "no bag"
    cycles = bagread.loop_cycles(bags[-1])
    r = cycles["response_ns"] if cycles else np.array([])
    r = r[r >= 0] * 1e-3
    if not len(r):
        return "no commanded cycles"
    p = np.percentile(r, [50, 99, 99.9])
    size = sum(f.stat().st_size for f in bags[-1].glob("*.mcap"))
    info = bagmeta.read_yaml(bags[-1]) or {}
    span = info.get("duration", {}).get("nanoseconds", 0) * 1e-9
    per_s = f", {size / span / 1e3:.0f} kB/s over its {span:.0f} s" if span else ""
    return (f"p50 {p[0]:.1f}  p99 {p[1]:.1f}  p99.9 {p[2]:.1f}  max {r.max():.1f} µs over "
            f"{len(r)} commanded cycles; bag {size / 1e6:.1f} MB{per_s} (idle and moving)")


def row(name: str, off, on, fmt: str = "{:10.1f}") -> str:
    def cell(v):
        return f"{'-':>10}" if v is None else fmt.format(v)
    change = ""
    if isinstance(off, (int, float)) and isinstance(on, (int, float)) and off:
        change = f"{(on - off) / off * 100:+7.1f} %"
    return f"{name:<28}{cell(off)}{cell(on)}  {change}"


def report(off: dict, on: dict, folder: Path, seconds: float) -> None:
    print(f"\n=== loop, {seconds:g} s of MoveJoints back and forth each: recording off | on ===")
    f_off, f_on = link_figures(off["link"]), link_figures(on["link"])
    for key in ("p50", "p99", "p99 worst", "p99.9", "p99.9 worst", "max"):
        print(row(f"response {key} (µs)", f_off.get(key), f_on.get(key)))
    for key, fmt in (("success", "{:10.5f}"), ("missed", "{:10d}"), ("longest", "{:10d}"),
                     ("executed", "{:10d}")):
        print(row(f"sim {key}", off["sim"][key], on["sim"][key], fmt))
    for phase in ("idle", "moving"):
        print(row(f"node CPU {phase} (%)", off[phase]["node_cpu"] * 100,
                  on[phase]["node_cpu"] * 100))
        print(row(f"received js+rs/s {phase}", off[phase]["js_rate"] + off[phase]["rs_rate"],
                  on[phase]["js_rate"] + on[phase]["rs_rate"]))
    print(row("goals (failed)", off["moves"], on["moves"], "{:10d}") +
          f"   ({len(off['failures'])} | {len(on['failures'])} failed)")
    if f_off and f_on:
        ratio = f_on["p99.9"] / f_off["p99.9"] - 1
        verdict = "within" if ratio < 0.10 else "NOT within"
        print(f"p99.9 with recording {ratio * 100:+.1f} % ({verdict} the 10 % target)")
    rr = recorder_rates(on)
    if rr:
        print(f"\nrecorder while moving: {rr['messages/s']:.0f} messages/s, "
              f"{rr['bytes/s'] / 1e3:.0f} kB/s on disk ({rr['bytes/s'] * 3600 / 1e9:.2f} GB/h), "
              f"dropped {rr['dropped']}, queue {rr['queue']} at the end")
    print(f"bag, every cycle: {bag_loop_figures(folder)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="of motion per run")
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO of the loop (0: none)")
    ap.add_argument("--hog", action="store_true", help="a busy process competes for the CPUs")
    ap.add_argument("--rounds", type=int, default=2,
                    help="off/on pairs, alternating (host noise comes in bursts: spread it)")
    ap.add_argument("--default-rates", action="store_true",
                    help="the node's default publish rates instead of 1 kHz joint/robot state")
    args = ap.parse_args()
    rates = {"diagnostics_rate": 2.0} if args.default_rates else None
    h = hog() if args.hog else None
    with tempfile.TemporaryDirectory(prefix="rci_bench_bags_") as tmp:
        try:
            runs: dict[str, list] = {"off": [], "on": []}
            for k in range(args.rounds):
                for kind in ("off", "on"):
                    folder = Path(tmp) / f"{k}" if kind == "on" else None
                    if folder is not None:
                        folder.mkdir()
                    t0 = host_steal_s()
                    r = run_node(args.model, args.seconds, args.priority, folder, rates)
                    r["steal"] = host_steal_s() - t0
                    runs[kind].append(r)
                    f = link_figures(r["link"])
                    print(f"round {k + 1} recording {kind:3}: p99.9 {f.get('p99.9', 0):7.1f} µs, "
                          f"max {f.get('max', 0):8.1f} µs, sim success "
                          f"{r['sim']['success']:.5f}, host steal {r['steal']:.2f} s", flush=True)
            off, on = merge(runs["off"]), merge(runs["on"])
        finally:
            if h is not None:
                h.kill()
                h.wait()
        print(f"{args.model}, loop priority {args.priority}, hog: {args.hog}, rates: "
              f"{'node defaults' if args.default_rates else 'joint_states + robot_state 1 kHz'}"
              f", load average {os.getloadavg()[0]:.2f}")
        report(off, on, Path(tmp) / f"{args.rounds - 1}", args.seconds * args.rounds)


if __name__ == "__main__":
    main()
