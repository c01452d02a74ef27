"""A simulated xMate controller speaking RCI (rci-wire.md) over real sockets, for tests and demos.

`python -m rci_driver.sim --help` runs one; `SimProcess` starts one as a subprocess on a random
loopback address; `SimControl` injects faults and reads what the controller saw (docs/sim.md).
"""

from rci_driver.sim.control import SimControl, SimControlError
from rci_driver.sim.options import SimOptions
from rci_driver.sim.process import SimProcess

__all__ = ["SimControl", "SimControlError", "SimOptions", "SimProcess"]
