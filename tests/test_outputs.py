"""A generation's files as outputs.Encoder writes them (reusing earlier generations' texts) are the
texts json.dumps / csv.writer give the whole state; the EA's parsed-genome cache is what parsing gives."""

from __future__ import annotations

import hashlib
import json
import random

import pytest

from dse_cli import config as cfgmod
from dse_cli.evolution.ea import Evolution
from dse_cli.genome import genome_from_dict
from dse_cli.genome.canonical import canonical_key
from dse_cli.records import DONE, FAIL, EvalRequest, EvalResult
from dse_cli.run import evolve as run
from dse_cli.run.outputs import Encoder
from dse_cli.template import load_template


class Noisy:
    """Fitness from the genome's size and the seed, an end position and two objectives; a few FAILs."""

    def __init__(self) -> None:
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        out = []
        for r in requests:
            rng = random.Random(r.seed)
            if rng.random() < 0.05:
                out.append(EvalResult(r.uid, r.index, FAIL, message="injected"))
                continue
            f = len(r.genome["transitions"]) + rng.gauss(0.0, 1.0)
            out.append(EvalResult(r.uid, r.index, DONE, f, objectives={"distance": f, "collision_time": rng.random()},
                                  end_xy_m=(rng.uniform(-1, 1), rng.uniform(-1, 1))))
        return out


def whole_files(p: run.Plan) -> tuple[str, str, str]:
    """The three files as a generation's state encodes in one go (what dse 0.5 wrote)."""
    evo = p.evolution
    body = json.dumps({**evo.checkpoint(), "config_sha256": run.config_hash(p.cfg)}, sort_keys=True)
    sha = hashlib.sha256(body.encode()).hexdigest()
    return (run.stats_csv(evo.rows), json.dumps(evo.hall_of_fame_json(), indent=1) + "\n",
            body[:-1] + f', "sha256": "{sha}"}}\n')


@pytest.mark.parametrize("over", [{}, {"mode_survival": "novelty"}, {"objectives": "distance,collision_time"},
                                  {"mode_clone": "sample", "size_hall_of_fame": 3}])
def test_encoded_files_equal_the_whole_state_encoded(tmp_path, over):
    cfg = cfgmod.load(None, {"seed": 5, "num_population": 12, "num_generations": 12, "num_re_eval": 3, **over},
                      cwd=tmp_path)
    p = run.plan(cfg, tmp_path / "run")
    evo, ev, enc = p.evolution, Noisy(), Encoder()
    while not evo.done:
        evo.step(ev)
        files = enc.files(p.run_dir, evo, run.config_hash(p.cfg))
        assert [f.name for f, _ in files] == ["stats.csv", "hall_of_fame.json", "checkpoint.json"]
        assert tuple(data.decode() for _, data in files) == whole_files(p)
        state = json.loads(files[2][1])
        assert state["sha256"] == run.content_hash(state)  # what a resume checks
    assert sum(r.failures for r in evo.rows) > 0 and len(evo.hall_of_fame) > 1


def test_an_encoder_starts_over_when_the_rows_change(tmp_path):
    """A run resumed in the same process (a new Evolution, new row objects) is encoded afresh."""
    cfg = cfgmod.load(None, {"seed": 2, "num_population": 6, "num_generations": 4}, cwd=tmp_path)
    p = run.plan(cfg, tmp_path / "run")
    enc = Encoder()
    for _ in range(3):
        p.evolution.step(Noisy())
        enc.files(p.run_dir, p.evolution, "x")
    state = json.loads(json.dumps(p.evolution.checkpoint(), sort_keys=True))
    p.evolution = Evolution(cfg, load_template(), state=state)
    p.evolution.rows = p.evolution.rows[:2]
    assert enc.stats_csv(p.evolution.rows) == run.stats_csv(p.evolution.rows)
    assert enc.stats_csv([]) == run.stats_csv([])


def test_the_parsed_genomes_the_ea_keeps_are_what_parsing_gives(tmp_path):
    """Children are kept as the operators made them, not parsed back from their dicts: the same genomes."""
    cfg = cfgmod.load(None, {"seed": 11, "num_population": 16, "num_generations": 15, "enable_long_bool": True},
                      cwd=tmp_path)
    evo = Evolution(cfg, load_template())
    ev = Noisy()
    while not evo.done:
        evo.step(ev)
        assert {i.uid for i in evo.population} <= set(evo._genomes)
        for ind in evo.population:
            parsed = genome_from_dict(ind.genome, evo.spec, "test")
            assert evo._genomes[ind.uid] == parsed
            assert evo._keys[ind.uid] == canonical_key(parsed)
