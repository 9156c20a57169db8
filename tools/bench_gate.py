"""`python tools/bench.py gate`'s robustness columns: how a run's best does away from the conditions it
evolved in. For the best of each run, 100 evaluations on fresh seeds (a stream disjoint from the run's
and from its post-evaluation) from the world's spawn poses (spawn_mode spawns), from random start poses
(spawn_mode random), and from random poses over 120-s episodes; the 10th percentile of fitness and of
gate passes of each (issue 29's target: a 10th percentile of >= 1 pass); and the evaluation with the
median fitness from random poses traced: what the robot does while it stands still."""

from __future__ import annotations

import csv
import statistics
from collections import Counter
from pathlib import Path
from typing import Any

from dse_cli import config as cfgmod
from dse_cli.episodes.assembly import prepare
from dse_cli.genome import genome_to_dict
from dse_cli.records import EvalRequest, EvalResult
from dse_cli.run.evaluate import load_genome_file, run_requests
from dse_cli.seeds import derive_seed

SEED = 29_000_000  # the fresh-seed stream of these evaluations (the run's seeds are small integers)
CONDITIONS = (("spawns", {"spawn_mode": "spawns"}), ("random", {"spawn_mode": "random"}),
              ("random 120 s", {"spawn_mode": "random", "time_eval": 120.0}))
STILL_M_PER_S = 0.01  # slower than this over a control cycle: not driving ...
SPIN_RAD_PER_S = 0.05  # ... and turning slower than this: standing still (else turning on the spot)


def p10(values: list[float]) -> float:
    """The 10th percentile (statistics.quantiles, exclusive method: no value outside the sample's range)."""
    return statistics.quantiles(values, n=10)[0] if len(values) > 1 else values[0]


def _setup(run_dir: Path, rank: int, over: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), "run").replace(num_bots=1, **over)
    prep = prepare(cfg)
    return prep, genome_to_dict(load_genome_file(run_dir / "hall_of_fame.json", prep.template, rank))


def evaluations(run_dir: Path, rank: int, n: int, over: dict[str, Any],
                trace_index: int | None = None) -> list[EvalResult]:
    """Hall-of-fame entry `rank` evaluated on n fresh seeds with the run's config and `over` over it
    (only the evaluation `trace_index` when given, with its trace)."""
    prep, genome = _setup(run_dir, rank, over)
    which = range(n) if trace_index is None else [trace_index]
    requests = [EvalRequest(0, genome, derive_seed(SEED, 0, i), i, 1, 0.0, trace=trace_index is not None)
                for i in which]
    return run_requests(prep, requests, apart=False)


def standing_still(result: EvalResult, time_cycle: float) -> tuple[float, float, str]:
    """The shares of cycles the robot stands still (neither drives nor turns) and turns on the spot, and
    the states it stands still or turns on the spot in (their share of those cycles)."""
    import math

    from dse_cli.pictures.behaviour_plot import COL

    rows = result.trace
    still = spin = 0
    where: Counter[str] = Counter()
    for a, b in zip(rows, rows[1:]):
        v = math.hypot(b[COL["x_m"]] - a[COL["x_m"]], b[COL["y_m"]] - a[COL["y_m"]]) / time_cycle
        w = abs(math.remainder(b[COL["yaw_rad"]] - a[COL["yaw_rad"]], math.tau)) / time_cycle
        if v < STILL_M_PER_S:
            still += w < SPIN_RAD_PER_S
            spin += w >= SPIN_RAD_PER_S
            where[f"{b[COL['state']]} ({b[COL['behaviour']]})"] += 1
    total = still + spin
    top = ", ".join(f"{k} {v / total:.0%}" for k, v in where.most_common(3)) if total else "-"
    n = max(1, len(rows) - 1)
    return still / n, spin / n, top


def robustness(run_dir: Path, rank: int, n: int = 100) -> dict[str, Any]:
    """The columns of one run's best: per condition the 10th percentiles of fitness and gate passes and
    the share of evaluations without a pass; the median random-pose evaluation's standing still."""
    out: dict[str, Any] = {}
    for label, over in CONDITIONS:
        results = evaluations(run_dir, rank, n, over)
        fit = [r.fitness for r in results]
        passes = [float(r.components.get("gate_passes", 0.0)) for r in results]
        out[label] = (p10(fit), p10(passes), sum(p < 1 for p in passes) / n)
        if label == "random":
            median = sorted(range(n), key=lambda i: fit[i])[n // 2]
            cfg = cfgmod.from_mapping(cfgmod.read_toml(run_dir / "config.toml"), "run")
            [traced] = evaluations(run_dir, rank, n, over, trace_index=median)
            out["still"] = standing_still(traced, cfg.time_cycle)
            out["median seed"] = derive_seed(SEED, 0, median)
    return out


HEADER = (f"{'seed':>4} {'p10 fit/passes, spawns':>22} {'random':>14} {'random 120 s':>14} "
          f"{'no pass (sp/rd/120)':>19}  median random-pose evaluation: still / turning on the spot, in which states")


def row(seed: int, r: dict[str, Any]) -> str:
    cells = [f"{r[c][0]:.2f}/{r[c][1]:.1f}" for c, _ in CONDITIONS]
    nopass = "/".join(f"{r[c][2]:.0%}" for c, _ in CONDITIONS)
    still, spin, states = r["still"]
    return (f"{seed:>4} {cells[0]:>22} {cells[1]:>14} {cells[2]:>14} {nopass:>19}  {still:.0%} / {spin:.0%} "
            f"(seed {r['median seed']}): {states}")


def summary(rows: list[dict[str, Any]]) -> str:
    robust = sum(r["random"][1] >= 1 for r in rows)
    return (f"10th percentile of gate passes >= 1 from random start poses: {robust} of {len(rows)} runs "
            f"(issue 29's target: 8 of 10)")


def write_csv(path: Path, seeds: list[int], rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["seed", *(f"{c}_{k}" for c, _ in CONDITIONS for k in ("p10_fitness", "p10_passes", "no_pass")),
                    "still_share", "spin_share", "still_states", "median_seed"])
        for s, r in zip(seeds, rows):
            w.writerow([s, *(f"{v:.4f}" for c, _ in CONDITIONS for v in r[c]), f"{r['still'][0]:.4f}",
                        f"{r['still'][1]:.4f}", r["still"][2], r["median seed"]])
