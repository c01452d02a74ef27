"""A session report: PNG plots and one HTML page from a recorded bag.

    python -m rci_driver.tools.report <bag> [--out DIR]

From the loop's cycles (/rci/loop; a bag without them falls back to rci_msgs/RobotState):
commanded vs measured joints, tracking error, torques, external wrench, the controller's command
success rate and the loop's response time over time, a response-time histogram; error onsets,
failed service calls and error log lines are marked on the time plots and listed on the page.
"""

from __future__ import annotations

import argparse
import html
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rci_driver import protocol as wire
from rci_driver.numeric import latency_percentiles
from rci_driver.recording import bagmeta, bagread
from rci_driver.recording.writer import ROSOUT_TOPIC

MAX_POINTS = 20_000  # per plotted line; longer series are strided (events use every cycle)
MAX_CYCLES = 200_000  # joint/torque/wrench columns read from longer bags: every k-th cycle
LOG_ERROR = 40


@dataclass
class Event:
    t: float  # s since the first cycle
    kind: str  # "error", "service", "log"
    text: str


@dataclass
class Report:
    folder: Path
    images: list[Path] = field(default_factory=list)
    page: Path | None = None
    events: list[Event] = field(default_factory=list)
    summary: dict = field(default_factory=dict)


def error_events(t: np.ndarray, errors: np.ndarray, robot_mode: np.ndarray) -> list[Event]:
    """Where an error bit turns on (with the bits' names) and where a reflex starts."""
    def onsets(x: np.ndarray) -> np.ndarray:
        before = np.zeros_like(x)
        before[1:] = x[:-1]
        return x & ~before

    out = []
    new = onsets(errors.astype(bool))
    for i in np.flatnonzero(new.any(axis=1)):
        out.append(Event(float(t[i]), "error", ", ".join(wire.error_names(new[i]))))
    for i in np.flatnonzero(onsets(robot_mode == wire.RobotMode.REFLEX)):
        out.append(Event(float(t[i]), "error", "robot mode REFLEX"))
    return sorted(out, key=lambda e: e.t)


def _stride(n: int) -> int:
    return max(1, -(-n // MAX_POINTS))



def _per_joint(plt, ts, measured, commanded, labels: tuple[str, str], unit: str, title: str,
               path: Path, rep) -> None:
    """One panel per joint: measured (solid) and commanded (dashed), the error events marked."""
    n = measured.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(11, 1.6 * n + 1), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(ts, measured[:, j], lw=1.0, label=labels[0])
        ax.plot(ts, commanded[:, j], lw=0.8, ls="--", label=labels[1])
        ax.set_ylabel(f"j{j + 1} ({unit})")
        _mark(ax, rep.events)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time (s)")
    _save(fig, path, rep.images)
    plt.close(fig)

def _mark(ax, events: list[Event]) -> None:
    colors = {"error": "red", "service": "orange", "log": "purple"}
    for e in events:
        ax.axvline(e.t, color=colors.get(e.kind, "grey"), lw=0.8, ls="--", alpha=0.7)


def _save(fig, path: Path, images: list[Path]) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    images.append(path)


def build(bag, out=None) -> Report:
    """Write the plots and index.html into `out` (default <bag>/report or <file>_report)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bag = Path(bag)
    stride = max(1, -(-bagread.loop_cycle_count(bag) // MAX_CYCLES))
    cycles = bagread.loop_cycles(bag, stride)
    source = "/rci/loop" + (f" (every {stride}th cycle for joints, torques and wrench)"
                            if stride > 1 else "")
    if cycles is None:
        cycles, source = bagread.robot_states(bag), "robot_state"
    if cycles is None or not len(cycles["t"]):
        raise ValueError(f"{bag}: no loop cycles (rci_msgs/LoopCycle) nor robot states "
                         "(rci_msgs/RobotState) to report on")
    folder = Path(out) if out else (bag / "report" if bag.is_dir() else
                                    bag.with_name(bag.stem + "_report"))
    folder.mkdir(parents=True, exist_ok=True)
    rep = Report(folder)
    t_abs = cycles["t"]
    t0 = float(t_abs[0])
    t = t_abs - t0
    n = cycles["q"].shape[1]
    sent = cycles["command_sent"]
    rep.events = error_events(t, cycles["errors"], cycles["robot_mode"])
    calls = bagread.messages(bag, "rci_msgs/msg/ServiceCall")
    for ts, _topic, m in calls:
        if not m.success:
            rep.events.append(Event(ts * 1e-9 - t0, "service", f"{m.service} failed: "
                                    f"{m.response_yaml}"))
    for ts, topic, m in bagread.messages(bag, "rcl_interfaces/msg/Log"):
        if topic == ROSOUT_TOPIC and m.level >= LOG_ERROR:
            rep.events.append(Event(ts * 1e-9 - t0, "log", f"[{m.name}] {m.msg}"))
    rep.events.sort(key=lambda e: e.t)
    idx = cycles["index"]  # the cycles the joint columns hold
    sent_h = sent[idx]
    k = _stride(len(idx))
    ts = t[idx][::k]
    q, qc = cycles["q"][::k], np.where(sent_h[:, None], cycles["q_c"], np.nan)[::k]

    _per_joint(plt, ts, q, qc, ("measured q", "commanded q_c"), "rad",
               "Joints: commanded vs measured", folder / "joints.png", rep)

    err = np.where(sent_h[:, None], cycles["q_c"] - cycles["q"], np.nan)
    fig, ax = plt.subplots(figsize=(11, 4))
    for j in range(n):
        ax.plot(ts, 1e3 * err[::k, j], lw=0.8, label=f"j{j + 1}")
    ax.set_title("Tracking error q_c - q (commanded cycles)")
    ax.set_ylabel("mrad")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=8, ncol=n)
    _mark(ax, rep.events)
    _save(fig, folder / "tracking_error.png", rep.images)
    plt.close(fig)

    tau_c = np.where(sent_h[:, None], cycles["tau_c"], np.nan)
    _per_joint(plt, ts, cycles["tau_m"][::k], tau_c[::k], ("measured tau_m", "commanded tau_c"),
               "Nm", "Joint torques", folder / "torques.png", rep)

    w = cycles["tau_ext_in_base"][::k]
    fig, (af, am) = plt.subplots(2, 1, figsize=(11, 5), sharex=True)
    for i, axis in enumerate("xyz"):
        af.plot(ts, w[:, i], lw=0.9, label=f"F{axis}")
        am.plot(ts, w[:, 3 + i], lw=0.9, label=f"M{axis}")
    af.set_ylabel("N")
    am.set_ylabel("Nm")
    am.set_xlabel("time (s)")
    af.set_title("Estimated external wrench (base frame)")
    af.legend(loc="upper right", fontsize=8, ncol=3)
    am.legend(loc="upper right", fontsize=8, ncol=3)
    _mark(af, rep.events)
    _mark(am, rep.events)
    _save(fig, folder / "wrench.png", rep.images)
    plt.close(fig)

    resp = cycles["response_ns"].astype(float)
    answered = resp >= 0
    fig, (ar, at) = plt.subplots(2, 1, figsize=(11, 5), sharex=True)
    kl = _stride(len(t))
    ar.plot(t[::kl], cycles["control_command_success_rate"][::kl], lw=1.0)
    ar.set_ylabel("success rate")
    ar.set_ylim(-0.05, 1.05)
    ar.set_title("Controller's command success rate and the loop's response time")
    if answered.any():
        ka = _stride(int(answered.sum()))
        at.plot(t[answered][::ka], resp[answered][::ka] * 1e-3, ".", ms=1.5)
    at.axhline(1000.0, color="red", lw=0.8, ls=":", label="1 ms cycle")
    at.set_ylabel("response (us)")
    at.set_xlabel("time (s)")
    at.legend(loc="upper right", fontsize=8)
    _mark(ar, rep.events)
    _mark(at, rep.events)
    _save(fig, folder / "link.png", rep.images)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    pct = {}
    if answered.any():
        us = resp[answered] * 1e-3
        ax.hist(us, bins=100, log=True)
        pct = dict(zip(("p50", "p99", "p99.9", "max"), latency_percentiles(us), strict=True))
        for name, v in pct.items():
            ax.axvline(v, color="red" if name == "max" else "black", lw=0.8, ls="--")
            ax.text(v, ax.get_ylim()[1], name, rotation=90, va="top", fontsize=7)
    else:
        ax.text(0.5, 0.5, "no response times in this bag", ha="center", transform=ax.transAxes)
    ax.set_xlabel("state received -> command sent (us)")
    ax.set_ylabel("cycles")
    ax.set_title("Loop response time")
    _save(fig, folder / "response_histogram.png", rep.images)
    plt.close(fig)

    info = bagmeta.read_yaml(bag if bag.is_dir() else bag.parent) or {}
    custom = info.get("custom_data") or {}
    rep.summary = {
        "bag": str(bag), "source": source,
        "model": bagread.recorded_model(bag) or "?",
        "duration (s)": f"{t[-1]:.3f}", "cycles": len(t), "commanded cycles": int(sent.sum()),
        "largest tracking error (mrad)": (f"{1e3 * np.nanmax(np.abs(err)):.3f}"
                                          if sent_h.any() else "-"),
        "service calls": len(calls),
        "dropped by the recorder": custom.get("rci_recorder.dropped", "?"),
        "lost in the ring": custom.get("rci_recorder.ring_lost", "?"),
    }
    for name, v in pct.items():
        rep.summary[f"response {name} (us)"] = f"{v:.1f}"
    rep.page = folder / "index.html"
    rep.page.write_text(_html(rep, calls, t0))
    return rep


def _html(rep: Report, calls: list, t0: float) -> str:
    e = html.escape
    rows = "".join(f"<tr><th>{e(str(k))}</th><td>{e(str(v))}</td></tr>"
                   for k, v in rep.summary.items())
    events = "".join(f"<tr><td>{x.t:.3f}</td><td>{e(x.kind)}</td><td>{e(x.text)}</td></tr>"
                     for x in rep.events) or "<tr><td colspan=3>none</td></tr>"
    services = "".join(
        f"<tr><td>{ts * 1e-9 - t0:.3f}</td><td>{e(m.service)}</td><td>{e(m.request_yaml)}</td>"
        f"<td>{e(m.response_yaml)}</td><td>{'yes' if m.success else 'NO'}</td></tr>"
        for ts, _topic, m in calls) or "<tr><td colspan=5>none</td></tr>"
    images = "".join(f'<h2>{e(p.stem.replace("_", " "))}</h2><img src="{e(p.name)}" '
                     f'alt="{e(p.stem)}">' for p in rep.images)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Session report</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}
table{{border-collapse:collapse;margin-bottom:1em}}td,th{{border:1px solid #ccc;padding:3px 8px;
text-align:left;font-size:90%}}img{{max-width:100%}}</style></head><body>
<h1>Session report</h1>
<table>{rows}</table>
<h2>Events</h2><p>Marked on the plots: red error onsets, orange failed service calls, purple
error log lines. Times in s from the first cycle.</p>
<table><tr><th>t (s)</th><th>kind</th><th>what</th></tr>{events}</table>
<h2>Service calls</h2>
<table><tr><th>t (s)</th><th>service</th><th>request</th><th>response</th><th>ok</th></tr>
{services}</table>
{images}
</body></html>
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rci_driver.tools.report",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="bag folder or .mcap file")
    p.add_argument("--out", type=Path, help="output folder (default <bag>/report)")
    a = p.parse_args(argv)
    if not a.bag.exists():
        print(f"report: {a.bag}: no such bag", file=sys.stderr)
        return 2
    try:
        rep = build(a.bag, a.out)
    except ValueError as e:
        print(f"report: {e}", file=sys.stderr)
        return 2
    print(f"report: {rep.page} ({len(rep.images)} plots, {len(rep.events)} events)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
