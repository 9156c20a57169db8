"""`dse study --backend ray`: each run of a study as one Ray task, which runs its `dse evolve` command
on whichever node has room (num_cpus = the run's num_worlds), in the same working directory: the
study directory must be on a file system every node shares, and dse installed at the same path.
Each run stays reproducible from its seed, wherever it runs. Ray is started by backends/ray.start_ray
(as for the Ray backend); with no ray_address an embedded local cluster on loopback serves the study alone."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any, Callable


def _run(cmd: list[str], cwd: str, log: str) -> int:
    with open(log, "wb") as fh:
        fh.write(("$ " + " ".join(cmd) + "\n").encode())
        fh.flush()
        return subprocess.run(cmd, cwd=cwd, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT).returncode


def run_on_ray(jobs: list[Any], dir_logs: Path, address: str, num_worlds: int,
               echo: Callable[[str], None]) -> dict[str, int]:
    """Run every job's command as a Ray task; returns run name -> exit code. Ctrl-C cancels them."""
    from ..backends.ray import start_ray

    ray = start_ray(address, os.cpu_count() or 1, "--backend ray")
    dir_logs.mkdir(parents=True, exist_ok=True)
    codes: dict[str, int] = {}
    try:
        task = ray.remote(num_cpus=min(num_worlds, int(ray.cluster_resources().get("CPU", 1))), max_retries=0)(_run)
        refs = {task.remote(j.cmd(), os.getcwd(), str((dir_logs / f"{j.name}.log").resolve())): j for j in jobs}
        for j in jobs:
            echo(f"{j.name}: submitted to Ray")
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                j = refs.pop(done[0])
                codes[j.name] = ray.get(done[0])
                echo(f"{j.name}: {'ok' if codes[j.name] == 0 else 'failed'} (exit code {codes[j.name]})")
        except KeyboardInterrupt:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
    finally:
        ray.shutdown()
    return codes
