"""The ROS 2 node: the only layer that imports rclpy. It may import every layer below it
(client, realtime, controllers, recording, ...) but not sim/ or tools/.

__main__ (entry point, parameters) -> driver.Driver (connects; owns the parts) -> manager
(controller transitions), publishers (state topics from a plain thread), services, actions,
commands (plugin command topics), diagnostics, status (readers of the real-time process).
"""
