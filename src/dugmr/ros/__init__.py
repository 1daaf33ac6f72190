"""The ROS 2 node of dugmr (``dugmr.ros.node``): a thin rclpy layer over :class:`dugmr.deploy.loop.ControlLoop`.

rclpy and the message packages come from a sourced ROS 2 (Humble or Jazzy); importing this package does not
need them, importing ``dugmr.ros.node`` does. See docs/deployment.md.
"""
