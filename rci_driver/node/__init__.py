"""The ROS 2 node (the only package besides recording/ that imports rclpy).

__main__ (entry point, parameters) -> driver.Driver (connects; owns the parts) -> manager
(controller transitions), publishers (state topics from a plain thread), services, actions,
commands (plugin command topics), diagnostics, status (readers of the real-time process).
"""
