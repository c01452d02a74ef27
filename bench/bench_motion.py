"""Per-call timing of the motion generators and the command shapers (the 1 kHz path).

Run: .venv/bin/python bench/bench_motion.py [--quick] [--model xMatePro7]
Prints p50 / p99 / p99.9 / max per call in microseconds next to the target (a Ruckig step
under 20 us from Python, p50). The garbage collector is paused while measuring, as in the
real-time loop. Runs in well under 30 s.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ruckig import InputParameter, OutputParameter, Ruckig  # noqa: E402

from rci_driver.motion import JointMotionGenerator, OnlineJointTarget  # noqa: E402
from rci_driver.shaping import CartesianShaper, JointShaper, ShapingConfig  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402

TARGET_US = 20.0
H = 0.001


def measure(step, n: int) -> np.ndarray:
    """Wall time of step(i) for i in range(n), microseconds."""
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        step(i)
        out[i] = (clock() - t0) / 1000.0
    return out


def report(name: str, us: np.ndarray, note: str = "") -> None:
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    verdict = "ok" if p50 < TARGET_US else "MISSED"
    print(f"  {name:34s} n={len(us):6d}  p50 {p50:7.1f}  p99 {p99:7.1f}  p99.9 {p999:7.1f}  "
          f"max {us.max():8.1f} us   target p50 < {TARGET_US:g} us: {verdict}  {note}")


def stream(spec, n: int, share: float = 0.6) -> np.ndarray:
    """A feasible joint trajectory from rest (exercises the shaper's pass mode)."""
    k = 0.9 * share
    w = np.linspace(2.0, 6.0, spec.n)
    amp = k * np.minimum.reduce([spec.dq_max / w, spec.ddq_max / w**2, spec.dddq_max / w**3])
    t = np.arange(1, n + 1)[:, None] * H
    return amp * (1.0 - np.cos(w * t))


def bench_ruckig_raw(spec, n: int) -> None:
    """The bare binding, for reference: one update per cycle, the target changing each cycle."""
    otg, inp, out = Ruckig(spec.n, H), InputParameter(spec.n), OutputParameter(spec.n)
    inp.max_velocity = (0.9 * spec.dq_max).tolist()
    inp.max_acceleration = (0.9 * spec.ddq_max).tolist()
    inp.max_jerk = (0.9 * spec.dddq_max).tolist()
    inp.current_position = [0.0] * spec.n
    rng = np.random.default_rng(1)
    goals = [rng.uniform(-1, 1, spec.n).tolist() for _ in range(64)]

    def hold_target(i):
        otg.update(inp, out)
        out.pass_to_input(inp)

    def new_target(i):
        inp.target_position = goals[i % 64]
        otg.update(inp, out)
        out.pass_to_input(inp)

    inp.target_position = goals[0]
    report("ruckig update (same target)", measure(hold_target, n))
    report("ruckig update (new target)", measure(new_target, n))


def bench_joint_shaper(spec, n: int) -> None:
    for cutoff in (1000.0, 100.0):
        sh = JointShaper(spec, ShapingConfig(cutoff_hz=cutoff))
        x = stream(spec, n)
        sh.reset(np.zeros(spec.n))
        us = measure(lambda i, sh=sh, x=x: sh.shape(x[i]), n)
        assert sh.mode == "pass"
        report(f"JointShaper.shape pass {cutoff:g}Hz", us, "(feasible stream, unchanged)")
    sh = JointShaper(spec, ShapingConfig(cutoff_hz=1000.0))
    far = 0.8 * spec.q_max
    sh.reset(0.8 * spec.q_min)
    k = min(n, 1500)
    us = measure(lambda i: sh.shape(far), k)
    report("JointShaper.shape chase (step)", us, "(point goal, no re-plan)")
    rng = np.random.default_rng(2)
    noisy = stream(spec, n) + rng.normal(0.0, 2e-3, (n, spec.n))
    sh.reset(np.zeros(spec.n))
    us = measure(lambda i: sh.shape(noisy[i]), n)
    report("JointShaper.shape chase (noise)", us, "(re-plans every cycle)")
    x = stream(spec, 3000)
    x[500:] += 0.1
    sh.reset(np.zeros(spec.n))
    modes = []
    us = measure(lambda i: (sh.shape(x[i]), modes.append(sh.mode)), 3000)
    merge = np.array([m == "merge" for m in modes])
    report("JointShaper.shape merge", us[merge], f"({merge.sum()} merge cycles after a jump)")
    sh.reset(0.8 * spec.q_min)
    for _ in range(500):
        sh.shape(far)
    us = measure(lambda i: sh.hold(), 300)
    report("JointShaper.hold (from speed)", us)


def bench_generators(spec, n: int) -> None:
    gen = JointMotionGenerator(spec, 1.0, 0.8 * spec.q_max)
    gen.start(0.8 * spec.q_min)
    k = min(n, round(gen.duration / H) - 1)
    report("JointMotionGenerator.step", measure(lambda i: gen.step(), k))
    tgt = OnlineJointTarget(spec, 1.0)
    tgt.reset(np.zeros(spec.n))
    tgt.set_target(0.5 * spec.q_max)
    report("OnlineJointTarget.step (following)", measure(lambda i: tgt.step(), min(n, 400)))
    rng = np.random.default_rng(3)
    goals = [rng.uniform(0.5 * spec.q_min, 0.5 * spec.q_max) for _ in range(64)]
    after = []

    def retarget(i):
        if i % 20 == 0:
            tgt.set_target(goals[(i // 20) % 64])
            t0 = time.perf_counter_ns()
            tgt.step()
            after.append((time.perf_counter_ns() - t0) / 1000.0)
        else:
            tgt.step()

    measure(retarget, n)
    report("OnlineJointTarget.step (retarget)", np.array(after), "(first step after set_target)")


def bench_cartesian(spec, n: int) -> None:
    t0 = np.eye(4)
    t0[:3, :3] = pin.exp3(np.array([np.pi, 0.0, 0.0]))
    t0[:3, 3] = (0.4, 0.0, 0.5)
    poses = []
    for t in np.arange(1, n + 1) * H:
        p = t0.copy()
        p[:3, :3] = t0[:3, :3] @ pin.exp3(np.array([0.3, 0.2, 0.0]) * (1 - np.cos(2 * t)))
        p[:3, 3] += (0.1 * (1 - np.cos(2 * t)), 0.05 * (1 - np.cos(3 * t)), 0.0)
        poses.append(p)
    for cutoff in (1000.0, 100.0):
        sh = CartesianShaper(spec, ShapingConfig(cutoff_hz=cutoff))
        sh.reset(t0)
        us = measure(lambda i, sh=sh: sh.shape(poses[i]), n)
        assert sh.mode == "pass"
        report(f"CartesianShaper.shape pass {cutoff:g}Hz", us)
    sh = CartesianShaper(spec, ShapingConfig(cutoff_hz=1000.0))
    far = t0.copy()
    far[:3, 3] += (0.4, 0.3, -0.2)
    far[:3, :3] = far[:3, :3] @ pin.exp3(np.array([0.5, -0.4, 0.8]))
    sh.reset(t0)
    us = measure(lambda i: sh.shape(far), min(n, 800))
    report("CartesianShaper.shape chase (step)", us, "(re-plans every cycle: chart moves)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer samples (for CI smoke runs)")
    ap.add_argument("--model", default="xMatePro7")
    args = ap.parse_args()
    n = 2000 if args.quick else 10000
    spec = load_spec(args.model)
    print(f"{args.model} ({spec.n} joints), {n} calls per case, gc paused")
    gc.collect()
    gc.disable()
    try:
        t_start = time.perf_counter()
        bench_ruckig_raw(spec, n)
        bench_joint_shaper(spec, n)
        bench_generators(spec, n)
        bench_cartesian(spec, n)
        print(f"done in {time.perf_counter() - t_start:.1f} s")
    finally:
        gc.enable()


if __name__ == "__main__":
    main()
