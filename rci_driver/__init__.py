"""rci_driver: a Python driver and ROS 2 node for ROKAE xMate arms over RCI."""

__all__ = ["Robot"]


def __getattr__(name: str):
    # Lazy, so `import rci_driver` stays cheap (no numpy/yaml until the client is used).
    if name == "Robot":
        from rci_driver.robot import Robot

        return Robot
    raise AttributeError(f"module 'rci_driver' has no attribute {name!r}")
