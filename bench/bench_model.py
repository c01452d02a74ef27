"""Timing of rci_driver.kinematics calls from Python (the 1 kHz path uses fk / fk_and_jacobian).

Run: .venv/bin/python bench/bench_model.py [--quick]
Prints p50 / p99 / p99.9 / max per call in microseconds next to the targets
(FK + Jacobian under 20 us, IK under 1 ms median from a near seed). Runs well under 30 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rci_driver.kinematics import IKError, RobotModel
from rci_driver.spec import load_spec

TARGETS_US = {"fk": 20.0, "fk_and_jacobian": 20.0, "jacobian": 20.0, "ik near seed": 1000.0}


def measure(fn, args_list) -> np.ndarray:
    """Per-call wall time in microseconds, one call per argument tuple."""
    out = np.empty(len(args_list))
    clock = time.perf_counter_ns
    for i, args in enumerate(args_list):
        t0 = clock()
        fn(*args)
        out[i] = (clock() - t0) / 1000.0
    return out


def report(name: str, us: np.ndarray, extra: str = "") -> None:
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    target = TARGETS_US.get(name)
    verdict = ""
    if target is not None:
        verdict = f"target p50 < {target:g} us: {'ok' if p50 < target else 'MISSED'}"
    print(f"  {name:22s} n={len(us):5d}  p50 {p50:9.1f}  p99 {p99:9.1f}  p99.9 {p999:9.1f}  "
          f"max {us.max():9.1f} us  {verdict}{extra}")


def bench_model(model: str, scale: float, rng: np.random.Generator) -> None:
    r = RobotModel(load_spec(model))
    s = r.spec
    r.set_tcp(np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.1], [0, 0, 0, 1.0]]))
    r.set_load(1.0, np.array([0.0, 0.0, 0.05]), np.diag([0.002, 0.002, 0.001]))
    print(f"{model} ({s.n} joints), TCP 0.1 m along flange z, 1 kg load")

    def qs(k, margin=0.9):
        return [rng.uniform(s.q_min * margin, s.q_max * margin) for _ in range(k)]

    n_fast = int(20000 * scale)
    for _ in range(200):  # warm up
        r.fk_and_jacobian(qs(1)[0])
    report("fk", measure(r.fk, [(q,) for q in qs(n_fast)]))
    report("fk_and_jacobian", measure(r.fk_and_jacobian, [(q,) for q in qs(n_fast)]))
    report("jacobian", measure(r.jacobian, [(q,) for q in qs(n_fast)]))
    dyn = [(q, rng.normal(0, 1, s.n), rng.normal(0, 2, s.n)) for q in qs(int(10000 * scale))]
    report("inverse_dynamics", measure(r.inverse_dynamics, dyn))
    report("gravity", measure(r.gravity, [(q,) for q, _, _ in dyn]))
    report("forward_dynamics", measure(r.forward_dynamics, dyn))

    def ik_cases(k, near: bool, psi_shift: float | None = None):
        cases = []
        for q in qs(k):
            T = r.fk(q)
            seed = np.clip(q + rng.normal(0, 0.05, s.n), s.q_min, s.q_max) if near else \
                np.zeros(s.n)
            psi = None
            if psi_shift is not None:
                psi = r.elbow_angle(q) + rng.uniform(-psi_shift, psi_shift)
            cases.append((T, seed, psi))
        return cases

    failures = [0]

    def ik(T, seed, psi):
        try:
            r.ik(T, seed, psi)
        except IKError:
            failures[0] += 1

    for label, cases in (
        ("ik near seed", ik_cases(int(1000 * scale), True)),
        ("ik far seed (zeros)", ik_cases(int(300 * scale), False)),
    ) + ((("ik near, psi +-0.2", ik_cases(int(500 * scale), True, 0.2)),) if s.has_elbow else ()):
        failures[0] = 0
        us = measure(ik, cases)
        report(label, us, f"  failures {failures[0]}/{len(cases)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a fifth of the samples")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for model in ("xMatePro7", "xMate3"):
        bench_model(model, 0.2 if args.quick else 1.0, rng)
    print(f"total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
