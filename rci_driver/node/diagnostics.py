"""diagnostic_msgs/DiagnosticArray and rci_msgs/LinkStatistics from the node's view of the loop.

Levels: link WARN below 95 % success (the robot's control_command_success_rate and ours, the
lower of the two), ERROR below 90 %, ERROR when no state arrives; robot ERROR with error bits set
or a safety stop held; real-time WARN without SCHED_FIFO or a PREEMPT_RT kernel; controller
ERROR when it failed, WARN when commands were dropped since the last report; recording ERROR
when writing the bag failed, WARN when the recorder dropped messages since the last report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from rci_driver import protocol as wire
from rci_driver.scheduling import RealtimeStatus
from rci_msgs.msg import LinkStatistics

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
WARN_BELOW, ERROR_BELOW = 0.95, 0.90


@dataclass
class Inputs:
    """Everything a report is built from (gathered by the publisher thread)."""

    status: object  # the STATUS_DTYPE record
    monitor: object  # status.LinkMonitor
    realtime: dict  # RealtimeStatus.as_dict() of the loop's process
    motor_power: bool | None
    safety_stop: int | None
    controller: str
    controller_status: str
    controller_message: str
    dropped_commands: int
    dropped_since_last: int
    last_drop: str
    tcp_connected: bool
    tcp_requests: int
    hardware_id: str = ""
    published: dict = field(default_factory=dict)  # messages published per state topic
    skipped: dict = field(default_factory=dict)  # due states not published (publisher behind)
    drained: int = 0  # states the publisher has read from the real-time child's log
    publisher_scheduling: str = ""  # what the OS gave the publisher's thread
    recording: dict | None = None  # SessionBag.status(); None: no recording status


def _kv(values: dict) -> list[KeyValue]:
    return [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]


def _status(name: str, level: bytes, message: str, values: dict, hw: str) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=f"rci_driver: {name}", message=message,
                            hardware_id=hw, values=_kv(values))


def link_rate(inp: Inputs) -> float | None:
    """The success rate judged: the lower of the robot's and ours, while moving."""
    st = inp.status
    if st is None or not st["moving"]:
        return None
    robot = float(st["state"]["control_command_success_rate"])
    ours = inp.monitor.success_rate
    return robot if ours is None else min(robot, ours)


def link_statistics(msg: LinkStatistics, inp: Inputs) -> LinkStatistics:
    st, mon = inp.status, inp.monitor
    rate = mon.success_rate
    msg.success_rate = 1.0 if rate is None else float(rate)
    if st is not None:
        p50, p99, p999, mx = (float(v) for v in st["response"])
        msg.response_time_p50, msg.response_time_p99 = p50, p99
        msg.response_time_p999, msg.response_time_max = p999, mx
        msg.rejected_packets = int(st["udp_rejected"] + st["udp_malformed"])
    msg.cycles = int(mon.cycles)
    msg.missed_cycles = int(mon.missed)
    msg.longest_miss_run = int(min(mon.longest_run, 2**32 - 1))
    msg.realtime_scheduling = bool(inp.realtime.get("fifo", False))
    return msg


def diagnostics(inp: Inputs) -> list[DiagnosticStatus]:
    st, mon, hw = inp.status, inp.monitor, inp.hardware_id
    out = []
    # -- link ---------------------------------------------------------------------------------
    if st is None or not st["connected"]:
        tcp = "TCP connected" if inp.tcp_connected else "TCP not connected either (retrying)"
        out.append(_status("link", ERROR, "not connected: no RobotState from the controller "
                           f"(check the HMI's PC address and port, the cable, RCI enabled); {tcp}",
                           {"tcp connected": inp.tcp_connected}, hw))
    else:
        rate = link_rate(inp)
        p = [f"{v * 1e3:.3f}" for v in st["response"]]
        values = {
            "moving": bool(st["moving"]),
            "robot success rate": f"{float(st['state']['control_command_success_rate']):.4f}",
            "driver success rate": "-" if mon.success_rate is None else f"{mon.success_rate:.4f}",
            "response p50 (ms)": p[0], "response p99 (ms)": p[1], "response p99.9 (ms)": p[2],
            "response max (ms)": p[3], "motion cycles": mon.cycles, "missed cycles": mon.missed,
            "longest miss run": mon.longest_run, "resends": int(st["resends"]),
            "late controller outputs": int(st["late"]),
            "stale states skipped": int(st["stale"]),  # duplicated or reordered datagrams
            "states passed over": int(st["skipped"]),  # queued behind a newer one
            "rejected datagrams": int(st["udp_rejected"] + st["udp_malformed"]),
            "rejected sources": int(st["udp_rejected"]),  # spoofed: not the controller's
            "malformed datagrams": int(st["udp_malformed"]),  # from it, but not a RobotState
            "states received": int(st["udp_received"]),
            # states the publisher has read (what its published and skipped are counted over)
            "states read by the publisher": inp.drained,
            "publisher scheduling": inp.publisher_scheduling,
            "tcp connected": inp.tcp_connected, "tcp requests": inp.tcp_requests,
            **{f"published {k}": v for k, v in inp.published.items()},
            # due states the publisher passed over for a newer one (it could not keep up)
            **{f"skipped {k}": v for k, v in inp.skipped.items()},
        }
        if rate is None:
            level, message = OK, "connected, idle (no commands expected)"
        elif rate < ERROR_BELOW:
            level, message = ERROR, f"success rate {rate:.1%} < {ERROR_BELOW:.0%}"
        elif rate < WARN_BELOW:
            level, message = WARN, f"success rate {rate:.1%} < {WARN_BELOW:.0%}"
        else:
            level, message = OK, f"success rate {rate:.1%}"
        if not inp.tcp_connected:
            level, message = ERROR, ("not connected over TCP (reconnecting): commands and "
                                     "services cannot work")
        out.append(_status("link", level, message, values, hw))
    # -- robot --------------------------------------------------------------------------------
    if st is not None and st["t_state"]:
        s = st["state"]
        errors = wire.error_names(s["errors"])
        stop = inp.safety_stop
        stop_name = "unknown" if stop is None else wire.SafetyStopState(stop).name
        values = {
            "robot mode": wire.RobotMode(int(s["robot_mode"])).name,
            "controller mode": wire.ControllerMode(int(s["controller_mode"])).name,
            "motion generator mode": wire.MotionGeneratorMode(int(s["motion_generator_mode"])).name,
            "motor power": "unknown" if inp.motor_power is None else
            ("on" if inp.motor_power else "off"),
            "safety stop": stop_name, "error bits": ", ".join(errors) or "none",
            "message_id": int(s["message_id"]),
        }
        if errors:
            held = f"; safety stop {stop_name} held" if stop not in (None, 0) else ""
            level, message = ERROR, ("error bits: " + ", ".join(errors) + held
                                     + " (call error_recovery)")
        elif stop not in (None, 0):
            level, message = ERROR, f"safety stop {stop_name} held"
        else:
            level, message = OK, f"{values['robot mode']}, motors {values['motor power']}"
        out.append(_status("robot", level, message, values, hw))
    # -- real-time scheduling -----------------------------------------------------------------
    rt = inp.realtime
    fifo, kernel_rt = bool(rt.get("fifo")), bool(rt.get("kernel_realtime"))
    level = OK if fifo and kernel_rt else WARN
    message = RealtimeStatus.from_dict(rt).summary() if rt else "not started"
    out.append(_status("realtime", level, message, rt, hw))
    # -- controller ---------------------------------------------------------------------------
    values = {"active": inp.controller or "none", "status": inp.controller_status,
              "dropped commands": inp.dropped_commands, "last dropped": inp.last_drop or "-"}
    if inp.controller_status == "failed":
        level, message = ERROR, f"{inp.controller} failed: {inp.controller_message}"
    elif inp.dropped_since_last:
        level, message = WARN, f"{inp.dropped_since_last} bad command(s) dropped: {inp.last_drop}"
    else:
        level = OK
        message = f"{inp.controller or 'none'} {inp.controller_status}"
    out.append(_status("controller", level, message, values, hw))
    if inp.recording is not None:
        out.append(recording(inp.recording, hw))
    return out


def recording(rec: dict, hw: str) -> DiagnosticStatus:
    """The session bag: ERROR when writing failed, WARN when writes were dropped (queue
    full) since the last report."""
    if not rec.get("enabled"):
        return _status("recording", OK, "off (recording.enabled is false)", {}, hw)
    values = {k: v for k, v in rec.items() if k not in ("enabled", "dropped since last")}
    if rec["error"]:
        level, message = ERROR, f"writing the bag failed: {rec['error']}"
    elif rec["dropped since last"]:
        level, message = WARN, (f"{rec['dropped since last']} message(s) dropped: the "
                                "recorder's queue was full")
    else:
        level, message = OK, f"recording to {rec['path']}"
    return _status("recording", level, message, values, hw)


def array(stamp, inp: Inputs) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = diagnostics(inp)
    return msg
