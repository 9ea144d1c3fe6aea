"""Adapters for real robots and their data (optional; the core never imports them).

``fastsmartway.robots.ros``: ROS 2 messages to the package's types and back, and offline
replay of rosbag2 / MCAP recordings with the pure-Python ``rosbags`` package (the optional
extra ``fastsmartway[ros]``). ``fastsmartway.robots.realsense``: RealSense framesets as views
(``fastsmartway[realsense]``). ``fastsmartway.robots.stretch``: the Hello Robot Stretch's base
and head behind the Sensor and Robot protocols. See ``docs/robots.md``.
"""
