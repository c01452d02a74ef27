"""The command-line tools on top of everything else: the demo (`make run`), the bringup (driver
with the built-in simulator, fake hardware, several arms), and the tools for a recorded session:
recover (a hard-killed bag), replay (to ROS topics, or into the simulator), report (plots and an
HTML page).

The only layer that may import any other, including sim/ (the demo and bringup start the
simulator, replay --into-sim drives it); nothing imports tools.
"""
