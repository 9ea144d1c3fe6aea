"""Adapters for real robots and their data (optional; the core never imports them).

``fastsmartway.robots.ros``: ROS 2 messages to the package's types and back, and offline
replay of rosbag2 / MCAP recordings with the pure-Python ``rosbags`` package (the optional
extra ``fastsmartway[ros]``). See ``docs/robots.md``.
"""
