"""Cyclone DDS for dse: one participant per robot link, the network profiles, QoS and ROS 2 names.

Network profiles (a Cyclone DDS XML configuration handed to this process's domain, never through the
environment):

- ``loopback``: only the ``lo`` interface, no multicast, the one peer 127.0.0.1, so discovery and
  data never leave the machine (the tests, the benchmarks, a Gazebo on this machine).
- ``lan``: the network interface the user names (``wlan0``, ``eth0``) with multicast discovery, as a
  TurtleBot3 and a ROS 2 workstation on one network do by default.

The domain id is always passed in (``ROS_DOMAIN_ID`` is not read: a robot's domain is part of its
target entry). QoS follows the TurtleBot3: its LDS driver publishes ``scan`` best-effort (sensor
data), ``turtlebot3_node`` publishes ``odom`` and reads ``cmd_vel`` reliable (Gazebo's diff-drive
too). A best-effort reader matches either kind of writer; a best-effort writer does not match a
reliable reader, which is what `wait_matched` reports as a QoS mismatch.

Writes happen from the caller's own loop (never from listener callbacks).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from cyclonedds.core import (
    DDSException,
    DDSStatus,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter, Publisher
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from ..errors import ConfigError, DseError
from . import messages as M
from .targets import MAX_DOMAIN_ID, NETWORKS, check_interface

# Cyclone DDS's numbers of the QoS policies a mismatch names (dds_qos_policy_id_t)
POLICY_NAMES = {2: "durability", 4: "deadline", 5: "latency budget", 6: "ownership", 8: "liveliness",
                10: "partition", 11: "reliability", 12: "destination order", 23: "data representation"}


# Fast DDS 3 (ROS 2 Kilted) sends XTypes type objects for every type with a sequence or array member
# (LaserScan, Odometry) that Cyclone DDS rejects ("ddsi_xt_type_init_impl with invalid type object"),
# so those topics never match. Cyclone's documented compatibility switch makes it ignore the type
# information of that vendor (eProsima's DDS vendor id, 1.15) and match on type names, as ROS 2 does;
# tests/test_ros2_interop.py checks Kilted and Jazzy (Fast DDS 2) against a real rclpy both ways.
IGNORE_TYPE_INFORMATION = "1.15"


class Ros2Error(DseError):
    """A robot link that cannot be made: nobody on a topic, a QoS mismatch, an interface that is down."""


def cyclone_config(network: str, interface: str = "") -> str:
    """The Cyclone DDS XML of a network profile."""
    if network == "loopback":
        general = ("<Interfaces><NetworkInterface name=\"lo\"/></Interfaces>"
                   "<AllowMulticast>false</AllowMulticast>")
        discovery = ("<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>"
                     "<Peers><Peer address=\"127.0.0.1\"/></Peers>")
    elif network == "lan":
        general = f"<Interfaces><NetworkInterface name=\"{interface}\"/></Interfaces>"
        discovery = ""
    else:
        raise ConfigError(f"network: '{network}' is not a network profile; use one of {', '.join(NETWORKS)}")
    return ("<CycloneDDS xmlns=\"https://cdds.io/config\"><Domain Id=\"any\">"
            f"<General>{general}</General><Discovery>{discovery}</Discovery>"
            f"<Compatibility><IgnoreTypeInformation>{IGNORE_TYPE_INFORMATION}</IgnoreTypeInformation></Compatibility>"
            # no tracing: any trace level opens Cyclone's default OutputFile, ./cyclonedds.log, in whatever
            # folder dse runs in (measured: "severe" wrote an empty one there)
            "<Tracing><Verbosity>none</Verbosity></Tracing></Domain></CycloneDDS>")


def topic_name(namespace: str, name: str) -> str:
    """The DDS topic of ROS 2 topic `name` under `namespace` ('/tb3_0', 'scan' -> 'rt/tb3_0/scan');
    a name starting with '/' is global ('/clock' -> 'rt/clock')."""
    if name.startswith("/"):
        return "rt" + name
    ns = namespace.strip("/")
    return f"rt/{ns}/{name}" if ns else f"rt/{name}"


def qos(kind: str, depth: int = 10) -> Qos:
    rel = Policy.Reliability.BestEffort if kind == "best_effort" else \
        Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
    return Qos(rel, Policy.Durability.Volatile, Policy.History.KeepLast(depth))


@dataclass(frozen=True)
class Endpoint:
    """A reader or writer and what an error about it says."""

    entity: Any
    ros_topic: str
    kind: str  # "reader", "writer", or "graph" (the ros_discovery_info writer)
    qos_kind: str
    msg_type: type

    def take(self) -> list[Any]:
        """Every valid sample waiting on this reader, oldest first (dispose notices left out)."""
        return [m for m in self.entity.take(N=1000) if isinstance(m, self.msg_type)]


class Node:
    """A DDS participant in one domain and network profile, with ROS 2 topic names under a namespace."""

    def __init__(self, domain_id: int, network: str = "loopback", interface: str = "", namespace: str = ""):
        if not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise ConfigError(f"domain_id: {domain_id} is out of range 0-{MAX_DOMAIN_ID}")
        if network == "lan":
            if not interface:
                raise ConfigError("network lan needs the network interface to use (interface, e.g. wlan0)")
            check_interface(interface, "interface")
        self.domain_id, self.network, self.interface, self.namespace = domain_id, network, interface, namespace
        try:
            self.domain: Domain | None = Domain(domain_id, cyclone_config(network, interface))
        except DDSException:  # this process has the domain already (two nodes of one test): share it
            self.domain = None
        # the USER_DATA every ROS 2 participant carries (rmw reads the security enclave from it)
        self.participant = DomainParticipant(domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))
        self.publisher = Publisher(self.participant)
        self._topics: dict[str, Topic] = {}
        self._endpoints: list[Endpoint] = []

    def ros_name(self, name: str) -> str:
        return topic_name(self.namespace, name)[2:]

    def _topic(self, name: str, msg_type: type) -> Topic:
        full = topic_name(self.namespace, name)
        if full not in self._topics:
            self._topics[full] = Topic(self.participant, full, msg_type)
        return self._topics[full]

    def reader(self, name: str, msg_type: type, qos_kind: str = "best_effort", depth: int = 10) -> Endpoint:
        r = DataReader(self.participant, self._topic(name, msg_type), qos(qos_kind, depth))
        r.set_status_mask(DDSStatus.SubscriptionMatched | DDSStatus.RequestedIncompatibleQos)
        self._endpoints.append(Endpoint(r, self.ros_name(name), "reader", qos_kind, msg_type))
        return self._endpoints[-1]

    def writer(self, name: str, msg_type: type, qos_kind: str = "reliable", depth: int = 10) -> Endpoint:
        w = DataWriter(self.publisher, self._topic(name, msg_type), qos(qos_kind, depth))
        w.set_status_mask(DDSStatus.PublicationMatched | DDSStatus.OfferedIncompatibleQos)
        self._endpoints.append(Endpoint(w, self.ros_name(name), "writer", qos_kind, msg_type))
        return self._endpoints[-1]

    def announce(self, node_name: str) -> None:
        """Show this participant in the ROS graph as the node <namespace>/<node_name> (`ros2 node list`,
        rclpy's get_node_names_and_namespaces), with the readers and writers made so far: what rmw
        publishes on ros_discovery_info (reliable, transient-local, the last message kept)."""
        def gid(entity: Any) -> M.Gid:
            return M.Gid(list(entity.get_guid().bytes))  # type: ignore[arg-type]  # (IDL types: plain lists)

        readers: Any = [gid(e.entity) for e in self._endpoints if e.kind == "reader"]
        writers: Any = [gid(e.entity) for e in self._endpoints if e.kind == "writer"]
        node = M.NodeEntitiesInfo(self.namespace if self.namespace.startswith("/") else "/" + self.namespace,
                                  node_name, readers, writers)
        topic = Topic(self.participant, "ros_discovery_info", M.ParticipantEntitiesInfo)
        self._topics["ros_discovery_info"] = topic
        w = DataWriter(self.publisher, topic, Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                                                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1)))
        self._endpoints.append(Endpoint(w, "ros_discovery_info", "graph", "reliable", M.ParticipantEntitiesInfo))
        w.write(M.ParticipantEntitiesInfo(gid(self.participant), [node]))  # type: ignore[arg-type]

    def where(self) -> str:
        via = f"network {self.network}" + (f" on {self.interface}" if self.interface else "")
        return f"domain {self.domain_id}, {via}"

    def wait_matched(self, endpoints: list[Endpoint], timeout_s: float, who: str = "") -> None:
        """Wait (on a WaitSet, no polling sleeps) until every endpoint has matched a peer; a QoS
        mismatch, or nothing within timeout_s, is a Ros2Error naming the topic and the fix."""
        ws = WaitSet(self.participant)
        for e in endpoints:
            ws.attach(e.entity)
        deadline = time.monotonic() + timeout_s
        prefix = f"{who}: " if who else ""
        while True:
            pending = []
            for e in endpoints:
                mismatch(e, prefix)
                e.entity.take_status()
                if matched_count(e) == 0:
                    pending.append(e)
            if not pending:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise Ros2Error(prefix + self.unmatched(pending[0], timeout_s))
            ws.wait(duration(seconds=min(left, 0.5)))

    def unmatched(self, e: Endpoint, timeout_s: float) -> str:
        """Why endpoint e matched nobody: nobody on its topic, or (from DDS discovery) peers on it that
        did not match, with the type they use."""
        peer = "publisher" if e.kind == "reader" else "subscriber"
        theirs = self.peer_types(e)
        ours = M.ROS_TYPES.get(e.msg_type, e.msg_type.__name__)
        if not theirs:
            return (f"no {peer} of {e.ros_topic} within {timeout_s:g} s ({self.where()}); check that the robot "
                    "(or dse serve-ros2) runs, with this domain id and namespace, on a network this machine reaches")
        if ours not in theirs:
            hint = "; set the target's cmd_vel to " + ("twist_stamped" if "TwistStamped" in theirs[0] else "twist") \
                if e.ros_topic.endswith("cmd_vel") else ""
            return (f"a {peer} of {e.ros_topic} is there but did not match within {timeout_s:g} s: it "
                    f"{'publishes' if peer == 'publisher' else 'reads'} {', '.join(theirs)}, dse "
                    f"{'reads' if e.kind == 'reader' else 'publishes'} {ours}{hint}")
        return (f"a {peer} of {e.ros_topic} ({ours}) is there but did not match within {timeout_s:g} s "
                f"({self.where()}): its type information or QoS disagree with dse's {e.kind} "
                f"({e.qos_kind}); check its QoS and DDS vendor")

    def peer_types(self, e: Endpoint) -> list[str]:
        """The ROS 2 types of the other participants' publishers (for a reader) or subscribers (for a
        writer) on e's topic, as DDS discovery knows them, matched or not."""
        from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription

        kind = BuiltinTopicDcpsPublication if e.kind == "reader" else BuiltinTopicDcpsSubscription
        reader = BuiltinDataReader(self.participant, kind)
        try:
            own = self.participant.get_guid()
            return sorted({ros_type(s.type_name) for s in reader.take(N=1000)
                           if s.topic_name == "rt" + e.ros_topic and s.participant_key != own})
        finally:
            reader.__del__()

    def wait_sample(self, e: Endpoint, timeout_s: float) -> Any | None:
        """The newest sample on reader `e` once one is there (waiting on a WaitSet), None after timeout_s."""
        cond = ReadCondition(e.entity, ViewState.Any | InstanceState.Any | SampleState.Any)
        ws = WaitSet(self.participant)
        ws.attach(cond)
        deadline = time.monotonic() + timeout_s
        while True:
            got = e.take()
            if got:
                return got[-1]
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ws.wait(duration(seconds=min(left, 0.2)))

    def close(self) -> None:
        """Delete what this node made, children first (readers and writers, topics, publisher,
        participant), then the domain, so that no C entity outlives the Python objects it refers to."""
        entities = [e.entity for e in self._endpoints] + list(self._topics.values())
        entities += [self.__dict__.pop(name, None) for name in ("publisher", "participant", "domain")]
        self._endpoints.clear()
        self._topics.clear()
        for obj in entities:
            if obj is not None:
                obj.__del__()


def ros_type(dds_type: str) -> str:
    """'sensor_msgs::msg::dds_::LaserScan_' -> 'sensor_msgs/msg/LaserScan' (other names as they are)."""
    parts = dds_type.split("::")
    if len(parts) == 4 and parts[2] == "dds_" and parts[3].endswith("_"):
        return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"
    return dds_type


def matched_count(e: Endpoint) -> int:
    if e.kind == "reader":
        return int(e.entity.get_subscription_matched_status().current_count)
    return int(e.entity.get_publication_matched_status().current_count)


def mismatch(e: Endpoint, prefix: str = "") -> None:
    """Raise a Ros2Error when a peer on e's topic was refused for incompatible QoS."""
    if e.kind == "reader":
        st = e.entity.get_requested_incompatible_qos_status()
        peer, theirs = "publisher", "best_effort" if e.qos_kind == "reliable" else "reliable"
    else:
        st = e.entity.get_offered_incompatible_qos_status()
        peer, theirs = "subscriber", "reliable" if e.qos_kind == "best_effort" else "best_effort"
    if st.total_count == 0:
        return
    policy = POLICY_NAMES.get(int(st.last_policy_id), f"policy {int(st.last_policy_id)}")
    hint = (f"the {peer} is probably {theirs}; set the target's {e.ros_topic.rsplit('/', 1)[-1]}_qos to {theirs}"
            if policy == "reliability" else "align the QoS of both sides")
    raise Ros2Error(f"{prefix}QoS mismatch on {e.ros_topic}: a {peer} was refused for incompatible "
                    f"{policy} (dse's {e.kind} is {e.qos_kind}); {hint}")


def acknowledged(e: Endpoint, timeout_s: float) -> bool:
    """Whether every matched reliable reader acknowledged what writer e wrote, within timeout_s. The
    C call's return code is read directly: cyclonedds-python 11.0.1's DataWriter.wait_for_acks raises
    AttributeError on a timeout (it compares with a non-existent Exception.DDS_RETCODE_TIMEOUT), which
    is exactly the case of a robot that died or left the network."""
    return int(e.entity._wait_for_acks(e.entity._ref, round(timeout_s * 1e9))) == 0
