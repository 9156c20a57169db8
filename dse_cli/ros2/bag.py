"""Recording to a rosbag2 (MCAP storage, through rosbags), for Foxglove or `ros2 bag play`
(cyclonedds and rosbags are imported only when a bag is opened).

Topics: ``<ns>/scan``, ``<ns>/odom``, ``<ns>/cmd_vel`` and the FSM's state ``<ns>/dse_state``
(std_msgs/String), each message stored as the very CDR bytes ROS 2 sends. The bag is written in a
hidden folder beside PATH and renamed to PATH when it is complete, so PATH is either a whole bag or
absent; a PATH that exists already is refused before anything starts.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path
from typing import Any, Callable, Iterator

from ..errors import ConfigError


def check_free(path: Path | None) -> None:
    if path is not None and path.exists():
        raise ConfigError(f"--bag {path}: exists already; rosbag2 folders are never overwritten (choose another "
                          "name or delete it)")


@contextlib.contextmanager
def open_bag(path: Path | None) -> Iterator[Callable[[str, Any, int], None] | None]:
    """A `record(topic, msg, t_ns)` that writes `msg` (a dse ROS 2 message) on ROS 2 topic `topic` ('/tb3_0/scan')
    to the bag at `path`; None: yields None, records nothing."""
    if path is None:
        yield None
        return
    from . import require

    require()
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from . import messages as M

    check_free(path)
    path = Path(path)
    hidden = path.parent / f".{path.name}.partial-{os.getpid()}"
    shutil.rmtree(hidden, ignore_errors=True)
    hidden.mkdir(parents=True)
    tmp = hidden / path.name  # the bag's own name: its .mcap file is named after it
    store = get_typestore(Stores.ROS2_HUMBLE)
    writer = Writer(tmp, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[str, Any] = {}

    def record(topic: str, msg: Any, t_ns: int) -> None:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, M.ROS_TYPES[type(msg)], typestore=store)
        writer.write(conns[topic], max(0, t_ns), msg.serialize())

    try:
        yield record
    finally:
        writer.close()
        os.replace(tmp, path)
        hidden.rmdir()


def read_bag(path: Path) -> list[tuple[str, int, Any]]:
    """(topic, t_ns, dse message) of every message in a bag dse wrote, in time order."""
    from rosbags.rosbag2 import Reader

    from . import messages as M

    by_name: dict[str, Any] = {name: cls for cls, name in M.ROS_TYPES.items()}
    out = []
    with Reader(path) as reader:
        for conn, t_ns, raw in reader.messages():
            out.append((conn.topic, t_ns, by_name[conn.msgtype].deserialize(bytes(raw))))
    return out
