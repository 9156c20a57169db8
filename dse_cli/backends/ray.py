"""The Ray backend: each world is a Ray actor holding one PyBullet client with num_bots bots — the
same Runner as a local world process, stepped by a thread of its own. The coordinator stays the one
scheduler: it submits requests to the actor, and a small thread per actor collects what ended and
forwards it over a local pipe, so the coordinator waits on Ray actors exactly as on world processes
(deadlines, kill and restart, requeue, events). Ray's own
restarts and task retries are off, so a genome that always crashes cannot loop.

Ray is imported only here, and only when ``backend = "ray"``. Usage statistics stay off unless
RAY_USAGE_STATS_ENABLED is set; no dashboard is started.
"""

from __future__ import annotations

import os
import queue
import threading
from multiprocessing import Pipe
from typing import Any

from ..config import Config
from ..errors import ConfigError
from ..records import EvalRequest

COLLECT_S = 0.2  # a collect call returns after at most this long without a result


class WorldActor:
    """The body of the Ray actor (wrapped with ray.remote, max_concurrency 2, in RayBackend): a thread
    steps the world continuously, as a world process does; ``submit`` hands it requests and
    ``collect`` returns what ended."""

    def __init__(self, cfg_data: dict[str, Any]):
        from .corecache import ensure_compiled
        from .worldproc import open_world

        ensure_compiled()  # this node's sources: another node's checkout may differ (its stamp check, ~1 ms)
        self.runner = open_world(cfg_data, "world actor")
        self.inbox: queue.Queue[list[tuple[int, EvalRequest]]] = queue.Queue()
        self.outbox: queue.Queue[tuple[int, Any]] = queue.Queue()
        threading.Thread(target=self._loop, name="dse-world", daemon=True).start()

    def _loop(self) -> None:
        while True:
            try:  # idle: wait for work; busy: take what is there and step on
                batch = self.inbox.get_nowait() if self.runner.active else self.inbox.get()
            except queue.Empty:
                batch = []
            for slot, request in batch:
                self.runner.start(slot, request)
            for item in self.runner.step():
                self.outbox.put(item)

    def pid(self) -> int:
        return os.getpid()

    def submit(self, batch: list[tuple[int, EvalRequest]]) -> None:
        self.inbox.put(batch)

    def collect(self, timeout: float) -> list[tuple[int, Any]]:
        """What ended: waits up to `timeout` s for the first, then takes all there are."""
        try:
            out = [self.outbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while not self.outbox.empty():
            out.append(self.outbox.get_nowait())
        return out


class RayWorld:
    """One world actor, seen by the coordinator through a pipe like a world process."""

    def __init__(self, actor_cls: Any, k: int, cfg_data: dict[str, Any]):
        import ray

        self.ray = ray
        self.actor = actor_cls.remote(cfg_data)
        self.conn, self._out = Pipe(duplex=False)
        self.sentinel = None
        self._dead = threading.Event()
        self._stopped = threading.Event()
        self.thread = threading.Thread(target=self._pump, name=f"dse-ray-world-{k}", daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        ray = self.ray
        try:
            self._out.send(("ready", ray.get(self.actor.pid.remote())))
            while not self._stopped.is_set():
                for slot, result in ray.get(self.actor.collect.remote(COLLECT_S)):
                    self._out.send(("result", slot, result))
        except Exception as exc:  # RayActorError, RayTaskError, a closed pipe: the actor is gone to us
            if self._stopped.is_set():
                return
            self._dead.set()
            try:
                self._out.send(("died", str(exc).strip() or type(exc).__name__))
            except OSError:
                pass

    def send(self, batch: list[tuple[int, EvalRequest]]) -> None:
        self.actor.submit.remote(batch)

    def dead(self) -> bool:
        return self._dead.is_set()

    def stop(self) -> None:
        self._stopped.set()

    def join(self, timeout: float) -> None:
        pass

    def kill(self) -> None:
        self._stopped.set()
        try:
            self.ray.kill(self.actor, no_restart=True)
        except Exception:  # already gone
            pass
        self.thread.join(1.0)
        self.conn.close()
        self._out.close()


def start_ray(address: str, num_cpus: int, what: str) -> Any:
    """Ray, connected to the cluster at `address`, or (address "") to an embedded local cluster of
    `num_cpus` CPUs on loopback that serves this process alone; one line for every way it cannot.
    `what` names the setting in that line (a config key, a flag). What the Ray backend and
    `dse study --backend ray` both start with."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise ConfigError(f"{what}: ray is not installed; pip install 'dse[ray]' (on every node of the "
                          "cluster)") from None
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": "ERROR"}
    if not address:  # an embedded local cluster on loopback
        # address "local": always a new cluster, never one found on the machine (a user's own, or a
        # stale /tmp/ray/ray_current_cluster left by a cluster that has gone)
        kwargs |= {"address": "local", "num_cpus": num_cpus, "_node_ip_address": "127.0.0.1"}
        # Ray turns 127.0.0.1 into the machine's network address unless it is in its single-machine
        # mode (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, read when ray is imported): an embedded cluster
        # serves only this process, so keep it on loopback
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = False
    else:
        kwargs["address"] = address
    try:
        ray.init(**kwargs)
    except Exception as exc:
        raise ConfigError(f"ray_address: cannot connect to the Ray cluster at '{address}': "
                          f"{str(exc).splitlines()[0]}") from None
    return ray


class RayBackend:
    def __init__(self, cfg: Config):
        self.owns_cluster = not cfg.ray_address
        self.ray = ray = start_ray(cfg.ray_address, max(cfg.num_worlds, os.cpu_count() or 1), "backend")
        cpus = ray.cluster_resources().get("CPU", 0)
        if cfg.num_worlds > cpus:
            self.close()
            raise ConfigError(f"num_worlds: {cfg.num_worlds} worlds need {cfg.num_worlds} CPUs, and the Ray "
                              f"cluster has {cpus:g}; lower --num-worlds or add nodes")
        self.actor_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0,  # type: ignore[call-overload]
                                    max_concurrency=2)(WorldActor)

    def start(self, k: int, cfg_data: dict[str, Any]) -> RayWorld:
        return RayWorld(self.actor_cls, k, cfg_data)

    def describe(self) -> dict[str, Any]:
        return {"backend": "ray", "ray": self.ray.__version__, "ray_nodes": len(self.ray.nodes()),
                "ray_cpus": self.ray.cluster_resources().get("CPU", 0), "ray_address": "embedded"
                if self.owns_cluster else "joined"}

    def close(self) -> None:
        if self.ray.is_initialized():
            self.ray.shutdown()  # an embedded cluster stops with it; a joined one keeps running
