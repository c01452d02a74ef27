"""Ruckig plumbing: building an online generator, planning a profile, stepping it by cycles.

One RCI cycle is spec.cycle_time; a controller's dt may span several cycles after lost or
skipped states, and every generator keeps to time across them (cycles_of, advance).
"""

from __future__ import annotations

from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)


def make_ruckig(n: int, dt: float, v, a, j, sync: Synchronization = Synchronization.Phase
                ) -> tuple[Ruckig, InputParameter, OutputParameter]:
    """One online Ruckig with its reusable input/output (created once, mutated every cycle)."""
    otg = Ruckig(n, dt)
    inp = InputParameter(n)
    inp.max_velocity = list(map(float, v))
    inp.max_acceleration = list(map(float, a))
    inp.max_jerk = list(map(float, j))
    inp.synchronization = sync
    return otg, inp, OutputParameter(n)


def set_rest(inp: InputParameter, position) -> None:
    """Current state = position at rest; target = the same point at rest."""
    n = inp.degrees_of_freedom
    p = [float(v) for v in position]
    inp.current_position = p
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = p
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.control_interface = ControlInterface.Position


def cycles_of(dt: float, cycle_time: float) -> int:
    """The whole cycles in a controller's dt (1 normally; more after lost or skipped states)."""
    return max(1, round(dt / cycle_time))


def advance(otg: Ruckig, inp: InputParameter, out: OutputParameter, cycles: int) -> Result:
    """Run an online Ruckig `cycles` cycles on: a stream keeps to time across lost states, so
    its samples stay on one jerk-limited profile (which any spacing of them respects)."""
    result = Result.Finished
    for _ in range(cycles):
        result = otg.update(inp, out)
        out.pass_to_input(inp)
        if result == Result.Finished:
            break
    return result


def plan_profile(otg: Ruckig, inp: InputParameter, traj: Trajectory, what: str) -> None:
    """The whole profile from inp into traj; ValueError saying what could not be planned."""
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as e:
        raise ValueError(f"{what}: Ruckig could not plan it: {str(e).strip()}") from e
    if result not in (Result.Working, Result.Finished):
        raise ValueError(f"{what}: Ruckig could not plan it ({result})")
