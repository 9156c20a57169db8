"""One vocabulary of how an evaluation ends (DONE, FAIL, TIMEOUT, CRASH) in results, exit codes,
swarm results and post_eval files."""

from __future__ import annotations

import csv
import json
import math

import pytest
from conftest import evolved

from dse_cli.episodes import swarm
from dse_cli.errors import DseError
from dse_cli.records import CRASH, DONE, EXIT_CODES, FAIL, RESULTS, TIMEOUT, EvalRequest, EvalResult, worst
from dse_cli.run import posteval


def test_the_worst_status_decides_the_exit_code():
    assert RESULTS == ("DONE", "FAIL", "TIMEOUT", "CRASH")
    assert [EXIT_CODES[s] for s in RESULTS] == [0, 1, 4, 5]
    assert worst([]) == DONE and worst([DONE, FAIL, DONE]) == FAIL
    assert worst([FAIL, TIMEOUT]) == TIMEOUT and worst([TIMEOUT, CRASH, FAIL]) == CRASH
    assert EvalResult(0, 0, TIMEOUT, message="it ran past time_timeout = 1 s").line == \
        "TIMEOUT: it ran past time_timeout = 1 s"


def test_a_swarm_ends_as_its_first_failed_bot():
    req = EvalRequest(3, {}, 1, 0, bots=3)
    bots = [EvalResult(3, 0, DONE, 1.0), EvalResult(3, 0, CRASH, message="died"), EvalResult(3, 0, FAIL, message="x")]
    r = swarm.combine(req, bots, "mean")
    assert (r.status, r.message) == (CRASH, "died") and math.isnan(r.fitness)


class Ending:
    """Evaluates to DONE, except: k 1 of each individual a TIMEOUT, k 2 a CRASH."""

    counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests):
        status = {1: TIMEOUT, 2: CRASH}
        return [EvalResult(r.uid, r.index, status.get(r.index, DONE), 1.0 if r.index not in status else math.nan,
                           message="" if r.index not in status else "why") for r in requests]


def test_post_eval_counts_each_status_and_reads_a_version_1_file(tmp_path):
    run_dir, cfg, _ = evolved(tmp_path)
    rows = posteval.post_evaluate(run_dir, cfg, ["kinematic"], 4, None, lambda ph: Ending())
    assert all((r["num_post"], r["num_fail_post"], r["num_timeout_post"], r["num_crash_post"]) == (2, 0, 1, 1)
               for r in rows)
    with (run_dir / "post_eval.csv").open() as f:
        header = next(csv.reader(f))
    assert header[:8] == ["rank", "uid", "fitness_run", "num_evals_run", "fitness_post", "std_post", "num_post",
                          "num_fail_post"]
    hof = json.loads((run_dir / "hall_of_fame.json").read_text())["individuals"]
    assert hof[0]["post_eval"]["kinematic"]["statuses"] == {"FAIL": 0, "TIMEOUT": 1, "CRASH": 1}
    store = json.loads((run_dir / "post_eval.json").read_text())
    assert store["version"] == 2
    # a version 1 file (dse 0.3: no status, simulation model 2) is refused, not mixed, and left as it was
    (run_dir / "post_eval.json").write_text(json.dumps(store | {"version": 1}))
    with pytest.raises(DseError, match="written by dse 0.3 .simulation model 2.*delete it"):
        posteval.post_evaluate(run_dir, cfg, ["kinematic"], 4, None, lambda ph: Ending())
    assert json.loads((run_dir / "post_eval.json").read_text())["version"] == 1


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_plugin_value_that_is_not_finite_is_its_bug_with_a_reason(value):
    from dse_cli.episodes.episode import BadValue, number

    with pytest.raises(BadValue, match="self.fitness to .*it must be a finite number"):
        number(value, "self.fitness")
    assert number(2, "self.fitness") == 2.0
