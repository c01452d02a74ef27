"""The real-time path: the 1 kHz loop (loop.py; the controller interface it runs, its config,
its per-run state and its statistics in controller.py, config.py, run_state.py and stats.py),
its use of the machine's scheduling (priority, spin slots, no collector during a cycle), the
shared-memory blocks (shm.py) and the records in them (records.py) through which the child
process (rtprocess.py) and the node exchange states, statistics and setpoints, the typed
messages on their pipe (messages.py), and the CPUs' idle time polled so that no wake-up waits
for a halted CPU (idle_poll.py, a script of its own per CPU). It may import the bottom modules
(errors, spec, geometry, scheduling, numeric), protocol, kinematics, description, motion, shaping
and client; never controllers, recording, node, sim or tools (the child builds a controller from its
"module:Class" name at run time, by importlib).
"""
