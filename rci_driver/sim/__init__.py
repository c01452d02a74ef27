"""The simulated xMate controller: it speaks RCI over real loopback sockets (TCP commands, the
1 kHz RobotState stream, RobotCommand answers) and owns everything a controller would decide on
its own: which command runs each cycle, the limit checks and reflexes, what a setter refuses, the
arm's physics, and the faults a robot cell or a network adds (docs/sim.md). It may import only
the bottom modules (errors, spec, geometry, scheduling, numeric), the protocol, the kinematics
and itself; never the client, whose checks it must not share (a wrong check shared by both
would pass every test). `python -m rci_driver.sim --help` runs one; `SimProcess` starts one as
a subprocess on a loopback address of its own; `SimControl` injects faults and reads what the
controller saw.
"""

from rci_driver.sim.control import SimControl, SimControlError
from rci_driver.sim.options import SimOptions
from rci_driver.sim.process import SimProcess

__all__ = ["SimControl", "SimControlError", "SimOptions", "SimProcess"]
