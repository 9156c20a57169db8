"""ROS 2 over DDS without a ROS install (the optional extra ``dse[ros2]``: cyclonedds and rosbags).

- ``messages``: the ROS 2 Humble messages as Cyclone DDS IDL types (wire format checked against rosbags)
- ``transport``: participants, network profiles (loopback, lan), QoS, ROS 2 topic names, discovery
- ``targets``: the ``ros2`` entries of eval_targets.json, checked before anything moves (no DDS import)
- ``target``: evaluating a genome on a ROS 2 robot in real time, with the safety stops
- ``serve``: ``dse serve-ros2``, a simulated TurtleBot3 exposed as a ROS 2 robot
- ``bag``: rosbag2 (MCAP) recording

Only ``targets`` may be imported without the extra; the others import cyclonedds.
"""

MISSING_EXTRA = "ROS 2 needs the optional extra: pip install 'dse[ros2]' (cyclonedds and rosbags)"


def require() -> None:
    """A ConfigError naming the extra when cyclonedds or rosbags is not installed."""
    import importlib.util

    from ..errors import ConfigError

    if importlib.util.find_spec("cyclonedds") is None or importlib.util.find_spec("rosbags") is None:
        raise ConfigError(MISSING_EXTRA)
