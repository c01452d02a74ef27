"""The package as shipped: a colcon build and install of both packages (marked `colcon`), the
interface packages' messages, and every code block and shell command in the README and docs/
run as written (test_docs, against the simulator and the node where they need one).
"""
