"""rci_driver: a Python driver and ROS 2 node for ROKAE xMate arms over RCI.

The public Python API: `from rci_driver import Robot, control, wire` (the client, the real-time
motions of controllers/run.py, and the protocol's types). The layers, bottom to top, are listed
in README.md ("Layout"); test/test_layers.py keeps their import direction.
"""

__all__ = ["Robot", "control", "wire"]


def __getattr__(name: str):
    # Lazy, so `import rci_driver` stays cheap (no numpy/yaml until the client is used).
    if name == "Robot":
        from rci_driver.client.robot import Robot

        return Robot
    if name == "control":
        from rci_driver.controllers import run

        return run
    if name == "wire":
        from rci_driver import protocol

        return protocol
    raise AttributeError(f"module 'rci_driver' has no attribute {name!r}")
