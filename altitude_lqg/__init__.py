"""Robust LQG/LTR altitude control for a quadrocopter (Rhein & Messnarz), as a ROS 2 package.

The control math (model, design, robustness, controller, sensors, simulation, identification)
imports no rclpy; the ROS 2 nodes in :mod:`altitude_lqg.nodes` are thin wrappers around it.
"""

__version__ = "0.1.0"
