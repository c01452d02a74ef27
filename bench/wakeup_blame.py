"""Why a real-time thread woke late: what ran on its CPU while it waited.

Runs a command (a bench) under `perf sched record` and, for every thread that ran at SCHED_FIFO
in it (the loops, the simulators; found by sampling /proc while it runs), prints how long its
wake-ups waited before it ran (perf's scheduling delay: woken -> on the CPU) and, for those over
--over-us, what ran on that CPU meanwhile, summed per task. `<idle>`: the CPU ran nothing, the
woken thread waited for the vCPU itself (the host's); a kernel thread (kdamond, kworker) on a
kernel without preemption (RealtimeStatus: "kernel preemption none") keeps its CPU until it
yields. The delay is not in a loop's response time (state received -> command sent), which
starts once it runs; it is in when the state reached it.

Needs root (perf's scheduler tracepoints, system-wide) and `perf` (Debian: linux-perf); the
trace is ~7 MB a second of a two-arm bench.

    sudo .venv/bin/python bench/wakeup_blame.py [--over-us 400] [--from S --to S] --
        .venv/bin/python bench/bench_loop.py --arms 2 --seconds 20 --hog
"""

from __future__ import annotations

import argparse
import bisect
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading

import numpy as np

_SCHED_FIFO = 1
_LINE = re.compile(r"\s*([\d.]+)\s+\[(\d+)\]\s+(.+?)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s*$")
_TID = re.compile(r"\[(\d+)(?:/\d+)?\]$")


def label(pid: int) -> str:
    """A process by what it runs: the simulator and its arm, else its script or module."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return "?"
    if not args:  # a kernel thread (migration/N, a threaded interrupt): its name
        try:
            with open(f"/proc/{pid}/comm") as f:
                return f"kernel {f.read().strip()}"
        except OSError:
            return "?"
    if "rci_driver.sim" in args:
        model = args[args.index("--model") + 1] if "--model" in args[:-1] else "?"
        return f"simulator {model}"
    if any("multiprocessing" in a for a in args):
        return "client (a multiprocessing child)"
    script = next((a for a in args[1:] if not a.startswith("-")), args[0] if args else "?")
    return os.path.basename(script)


def sample_realtime_threads(stop: threading.Event, out: dict[int, str]) -> None:
    """Every 0.2 s until `stop`: each thread at SCHED_FIFO -> its process's label."""
    while not stop.wait(0.2):
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                if int(tid) in out:
                    continue
                try:
                    with open(f"/proc/{pid}/task/{tid}/stat") as f:
                        fields = f.read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if int(fields[38]) == _SCHED_FIFO:  # field 41 of proc(5): policy
                    out[int(tid)] = f"{label(int(pid))} [{tid}]"


def parse_timehist(text: str):
    """perf sched timehist lines -> per CPU [(start, end, task)] and per tid [(woken, start)],
    times in s."""
    runs: dict[int, list] = collections.defaultdict(list)
    waits: dict[int, list] = collections.defaultdict(list)
    for line in text.splitlines():
        m = _LINE.match(line)
        if m is None:
            continue
        t, cpu, task, _, delay, ran = m.groups()
        end, start = float(t), float(t) - float(ran) * 1e-3
        runs[int(cpu)].append((start, end, task))
        tid = _TID.search(task)
        if tid is not None:
            waits[int(tid.group(1))].append((start - float(delay) * 1e-3, start, int(cpu)))
    for r in runs.values():
        r.sort()
    return runs, waits


def blame(runs, cpu: int, woken: float, start: float) -> collections.Counter:
    """What ran on `cpu` between `woken` and `start` (s per task)."""
    spans = runs[cpu]
    i = max(bisect.bisect_left(spans, (woken,)) - 1, 0)
    out: collections.Counter = collections.Counter()
    for s, e, task in spans[i:]:
        if s >= start:
            break
        if e > woken:
            out[task] += min(e, start) - max(s, woken)
    return out


def name_of(task: str, threads: dict[int, str]) -> str:
    """perf's "comm[tid/pid]", or the label of a real-time thread of the run."""
    tid = _TID.search(task)
    return threads.get(int(tid.group(1)), task) if tid else task


def report(runs, waits, threads: dict[int, str], over: float, window) -> None:
    print(f"wake-up -> running (perf sched delay), µs; blame: what ran on that CPU during the "
          f"waits over {over * 1e6:.0f} µs, ms in all")
    for tid, name in sorted(threads.items(), key=lambda kv: kv[1]):
        w = [x for x in waits.get(tid, ()) if window[0] <= x[0] <= window[1]]
        if not w:
            continue
        d = np.array([s - k for k, s, _ in w]) * 1e6
        p50, p99, p999 = np.percentile(d, [50, 99, 99.9])
        print(f"{name:48s} wake-ups {len(d):6d}  p50 {p50:6.1f}  p99 {p99:6.1f}  "
              f"p99.9 {p999:7.1f}  max {d.max():8.1f}  over {over * 1e6:.0f}: "
              f"{int((d > over * 1e6).sum())}")
        total: collections.Counter = collections.Counter()
        for woken, start, cpu in w:
            if start - woken > over:
                total.update(blame(runs, cpu, woken, start))
        if total:
            who = ", ".join(f"{name_of(k, threads)} {v * 1e3:.1f}" for k, v in total.most_common(6))
            print(f"{'':48s} behind: {who}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--over-us", type=float, default=400.0,
                    help="wake-ups that waited longer than this are attributed (default 400)")
    ap.add_argument("--from", dest="t_from", type=float, default=0.0,
                    help="only wake-ups from this many s after the command started")
    ap.add_argument("--to", dest="t_to", type=float, default=float("inf"),
                    help="only wake-ups until this many s after the command started")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- the command to run")
    args = ap.parse_args()
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not cmd:
        ap.error("give the command to run after --")
    if shutil.which("perf") is None:
        print("wakeup_blame: perf is not installed (Debian: apt install linux-perf)")
        return 2
    threads: dict[int, str] = {}
    stop = threading.Event()
    sampler = threading.Thread(target=sample_realtime_threads, args=(stop, threads), daemon=True)
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "sched.data")
        sampler.start()
        try:
            record = ["perf", "sched", "record", "-a", "-o", data, "--", *cmd]
            rc = subprocess.run(record).returncode
        finally:
            stop.set()
            sampler.join()
        hist = subprocess.run(["perf", "sched", "timehist", "-i", data], capture_output=True,
                              text=True)
        if hist.returncode != 0 or not hist.stdout:
            print(f"wakeup_blame: perf sched timehist failed: {hist.stderr.strip()[-300:]}")
            return 2
    runs, waits = parse_timehist(hist.stdout)
    first = min((r[0][0] for r in runs.values() if r), default=0.0)  # the trace's own clock
    report(runs, waits, threads, args.over_us * 1e-6,
           (first + args.t_from, first + args.t_to))
    return rc


if __name__ == "__main__":
    sys.exit(main())
