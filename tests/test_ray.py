"""The Ray backend on a real local Ray cluster on 127.0.0.1: the same results as the local backend,
fault injection into actors, and no Ray process left behind."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import (
    DSE,
    LONGER,
    SMALL,
    UNENDING,
    alive,
    cluster_env,
    evolve_in_process,
    fault_a_world,
    generations_done,
    ray_processes,
    results_of,
    resume_equals_reference,
    start_cli,
    stop_cluster,
    wait_for,
    world_pids,
)

ray = pytest.importorskip("ray")
pytestmark = [pytest.mark.ray, pytest.mark.sim]
RAY = str(Path(sys.executable).parent / "ray")
LONG = {"num_generations": 6, "time_eval": 10.0}


def start_head(port: int, cpus: int, env: dict[str, str]) -> None:
    res = subprocess.run([RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", f"--num-cpus={cpus}",
                          "--include-dashboard=false", "--disable-usage-stats"], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory) -> Path:
    return evolve_in_process(tmp_path_factory.mktemp("local") / "run", **LONG)


def test_embedded_cluster_gives_the_local_results_and_leaves_nothing(small_run, tmp_path, tag):
    d = evolve_in_process(tmp_path / "run", backend="ray", num_worlds=2, num_bots=2)
    assert results_of(d) == results_of(small_run)
    import json

    v = json.loads((d / "versions.json").read_text())
    assert v["backend"] == "ray" and v["ray"] == ray.__version__ and v["ray_nodes"] == 1
    assert wait_for(lambda: not ray_processes(tag), timeout=20), ray_processes(tag)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_joins_a_running_head_node_and_leaves_it_running(small_run, tmp_path, tag):
    port = free_port()
    env = cluster_env()
    start_head(port, 2, env)
    try:
        res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--run-dir", str(tmp_path / "run"),
                              "--backend", "ray", "--ray-address", f"127.0.0.1:{port}", "--num-worlds", "2",
                              *[a for k, v in SMALL.items() for a in (f"--{k.replace('_', '-')}", str(v))]],
                             capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 0, res.stderr
        assert results_of(tmp_path / "run") == results_of(small_run)
        assert ray_processes(tag), "dse stopped the user's cluster"
        lines = [Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode() for pid in ray_processes(tag)]
        assert all("192." not in line and "10." not in line.split("--node_ip_address=")[-1][:3]
                   for line in lines if "--node_ip_address=" in line)
        status = subprocess.run([RAY, "status", f"--address=127.0.0.1:{port}"], capture_output=True, text=True,
                                timeout=60, env=env)
        assert status.returncode == 0
    finally:
        stop_cluster(tag)
    assert not ray_processes(tag)


def test_too_many_worlds_for_the_cluster_is_a_clear_error(tmp_path, tag):
    port = free_port()
    env = cluster_env()
    start_head(port, 1, env)
    try:
        res = subprocess.run([DSE, "evolve", "--quiet", "--run-dir", str(tmp_path / "run"), "--backend", "ray",
                              "--ray-address", f"127.0.0.1:{port}", "--num-worlds", "3"],
                             capture_output=True, text=True, timeout=300, env=env)
        assert res.returncode == 2 and "num_worlds" in res.stderr and "Traceback" not in res.stderr
    finally:
        stop_cluster(tag)


def test_killed_actor_loses_nothing(longer_reference, tmp_path, tag):
    fault_a_world(tmp_path / "run", longer_reference, signal.SIGKILL, 0, ("crash", "restart"),
                  "--backend", "ray", "--no-report", timeout=120, **LONGER)
    assert wait_for(lambda: not ray_processes(tag), timeout=20), ray_processes(tag)


def test_hung_actor_is_killed_at_the_deadline_and_replaced(longer_reference, tmp_path, tag):
    fault_a_world(tmp_path / "run", longer_reference, signal.SIGSTOP, 1, ("timeout", "restart"),
                  "--backend", "ray", "--no-report", timeout=120, time_timeout=5.0, **LONGER)  # (see test_evolve)
    assert wait_for(lambda: not ray_processes(tag), timeout=20), ray_processes(tag)


def test_interrupted_ray_run_leaves_nothing_and_resumes_on_the_local_backend(local_reference, tmp_path, tag):
    d = tmp_path / "run"
    # a run that cannot end before the signal, however slowly this test is scheduled (a generation takes
    # ~0.1 s: a 6-generation run could end between the check and the signal); resumed to the reference's length
    proc = start_cli(d, "--backend", "ray", "--no-report", num_worlds=2, **{**LONG, "num_generations": UNENDING})
    assert wait_for(lambda: generations_done(d) >= 2, timeout=120)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    assert wait_for(lambda: not ray_processes(tag), timeout=20), ray_processes(tag)
    pids = world_pids(d)
    assert not any(alive(p) for p in pids)
    resume_equals_reference(d, local_reference, LONG, tmp_path, "--backend", "local")


def test_local_run_resumes_on_ray(local_reference, tmp_path, tag):
    d = tmp_path / "run"
    proc = start_cli(d, "--no-report", num_worlds=2, **LONG)
    assert wait_for(lambda: generations_done(d) >= 2, timeout=120)
    proc.kill()
    proc.wait(10)
    time.sleep(0.5)
    res = subprocess.run([DSE, "evolve", "--quiet", "--no-report", "--resume", str(d), "--backend", "ray"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert results_of(d) == results_of(local_reference)
    assert wait_for(lambda: not ray_processes(tag), timeout=20), ray_processes(tag)
