"""Session recording: every driver session into an MCAP bag (rosbag2's ros2 profile) by a
writer of its own (writer.py, the schema and sizes of the loop records), and the readers of a bag
(bagread.py, bagmeta.py) that the tools build on (tools/: recover, replay, report).

Imports the bottom modules and protocol; no rclpy (messages arrive serialised). See
docs/recording.md. `Recorder` is what the node uses.
"""

from rci_driver.recording.bagmeta import (
    QOS_DEFAULT,
    QOS_LATCHED,
    QOS_SENSOR,
    profile_of,
    qos_profile,
    qos_yaml,
)
from rci_driver.recording.cdrsize import serialize
from rci_driver.recording.writer import (
    LOOP_TOPIC,
    PARAMETERS_TOPIC,
    ROBOT_MODEL_TOPIC,
    SERVICE_TOPIC,
    Recorder,
)

__all__ = ["LOOP_TOPIC", "PARAMETERS_TOPIC", "QOS_DEFAULT", "QOS_LATCHED", "QOS_SENSOR",
           "ROBOT_MODEL_TOPIC", "SERVICE_TOPIC", "Recorder", "profile_of", "qos_profile",
           "qos_yaml", "serialize"]
