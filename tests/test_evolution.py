"""The EA loop against a fake evaluator: determinism, resume, re-evaluation, failures, plug-ins."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import statistics
from pathlib import Path

import pytest

from dse_cli import config as cfgmod
from dse_cli.errors import PluginError
from dse_cli.evolution.ea import Evolution, Individual, creation_count, effective_spec, load_evolver, rank_key
from dse_cli.genome import genome_from_dict, genome_to_dict, operators
from dse_cli.records import CRASH, DONE, FAIL, TIMEOUT, TIMING, EvalRequest, EvalResult
from dse_cli.seeds import derive_seed
from dse_cli.template import load_template


class FakeEvaluator:
    """Fitness = number of transitions + a small seed-derived noise; FAIL for the uids in `fail`."""

    def __init__(self, fail: set[int] | None = None) -> None:
        self.fail = fail or set()
        self.calls: list[list[EvalRequest]] = []
        self.counters = {"retries": 0, "restarts": 0, "timeouts": 0}

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        self.calls.append(list(requests))
        self.counters["retries"] += 1
        out = []
        for r in requests:
            if r.uid in self.fail:
                out.append(EvalResult(r.uid, r.index, FAIL, message="injected"))
            else:
                out.append(EvalResult(r.uid, r.index, DONE, len(r.genome["transitions"]) + (r.seed % 1000) / 1e4))
        return out


def make_cfg(tmp_path: Path, **over):
    base = {"seed": 7, "num_population": 10, "num_generations": 5, "num_re_eval": 2, "ratio_offspring": 0.5,
            "size_hall_of_fame": 5}
    return cfgmod.load(None, {**base, **over}, cwd=tmp_path)


@pytest.fixture(scope="module")
def tmpl():
    return load_template()


def run(cfg, tmpl, gens: int, evolver=None, evaluator=None) -> Evolution:
    evo = Evolution(cfg, tmpl, evolver)
    evaluator = evaluator or FakeEvaluator()
    for _ in range(gens):
        evo.step(evaluator)
    return evo


def comparable(rows) -> list[tuple]:
    return [tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                  for k, v in dataclasses.asdict(r).items() if k not in TIMING) for r in rows]


def test_effective_spec_and_creation_count(tmp_path, tmpl):
    cfg = make_cfg(tmp_path, max_transitions=5, num_transitions_creation=2)
    spec = effective_spec(cfg, tmpl)
    assert spec.max_transitions == 5
    assert spec.max_transitions_same == tmpl.spec.max_transitions_same
    assert spec.enable_long_bool == tmpl.spec.enable_long_bool
    assert creation_count(cfg, tmpl) == 2
    assert creation_count(make_cfg(tmp_path), tmpl) == tmpl.num_transitions_creation


def test_same_seed_same_run_other_seed_other_run(tmp_path, tmpl):
    a, b = run(make_cfg(tmp_path), tmpl, 5), run(make_cfg(tmp_path), tmpl, 5)
    assert comparable(a.rows) == comparable(b.rows)
    assert a.hall_of_fame_json() == b.hall_of_fame_json()
    c = run(make_cfg(tmp_path, seed=8), tmpl, 5)
    assert c.hall_of_fame_json() != a.hall_of_fame_json()


def test_resume_through_json_continues_exactly(tmp_path, tmpl):
    cfg = make_cfg(tmp_path)
    whole = run(cfg, tmpl, 5)
    first = run(cfg, tmpl, 2)
    state = json.loads(json.dumps(first.checkpoint(), sort_keys=True))
    resumed = Evolution(cfg, tmpl, state=state)
    assert resumed.generation == 2 and resumed.rng.getstate() == first.rng.getstate()
    ev = FakeEvaluator()
    for _ in range(3):
        resumed.step(ev)
    assert comparable(resumed.rows) == comparable(whole.rows)
    assert resumed.hall_of_fame_json() == whole.hall_of_fame_json()
    assert json.loads(json.dumps(resumed.checkpoint()))["next_uid"] == whole.next_uid


def test_population_size_and_requests_per_generation(tmp_path, tmpl):
    cfg = make_cfg(tmp_path, ratio_offspring=0.3, num_re_eval=4, num_generations=3)
    ev = FakeEvaluator()
    evo = Evolution(cfg, tmpl)
    while not evo.done:
        row = evo.step(ev)
        assert len(evo.population) == 10
        assert row.evaluations == len(ev.calls[-1])
    assert evo.generation == 4 and len(evo.rows) == 4
    assert [len(c) for c in ev.calls] == [10, 7, 7, 7]
    assert [r.re_evaluations for r in evo.rows] == [0, 4, 4, 4]
    assert [r.retries for r in evo.rows] == [1, 1, 1, 1]  # per-generation differences of the counters
    uids = [q.uid for c in ev.calls for q in c if q.index == 0]
    clones = sum(r.clones_merged for r in evo.rows)
    assert uids == list(range(19 - clones))  # assigned in creation order; a clone gets no uid
    for c in ev.calls:
        for q in c:
            assert q.seed == derive_seed(7, q.uid, q.index)
            genome_from_dict(q.genome, evo.spec, "request")  # every genome is valid for the spec


def test_re_evaluation_requests_follow_the_offspring(tmp_path, tmpl):
    cfg = make_cfg(tmp_path, num_population=6, num_re_eval=3, ratio_offspring=0.5)
    evo = Evolution(cfg, tmpl)
    rng = random.Random(0)
    samples = {0: [5.0, 5.0], 1: [3.0], 2: [7.0], 3: [3.0], 4: [], 5: [1.0, 1.0, 1.0]}
    evo.population = [Individual(uid, genome_to_dict(operators.create(evo.spec, rng, 3)), 0, list(s),
                                 failures=1 if uid == 4 else 0) for uid, s in samples.items()]
    evo.generation, evo.next_uid = 1, 6
    ev = FakeEvaluator()
    row = evo.step(ev)
    reqs = ev.calls[0]
    n_new = 3 - row.clones_merged
    assert [q.index for q in reqs[:n_new]] == [0] * n_new and [q.uid for q in reqs[:n_new]] == list(range(6, 6 + n_new))
    re = reqs[-3:]
    # the best upper confidence bounds: 7 (one sample), 5 (two), then 3 (one; uid 1 is older than 3)
    assert [q.uid for q in re] == [2, 0, 1]
    for uid, s in samples.items():  # a clone's sample and a re-evaluation of one individual: the next indices
        got = [q.index for q in reqs if q.uid == uid]
        assert got == list(range(len(s) + (uid == 4), len(s) + (uid == 4) + len(got)))


def test_rank_key_nan_worst_then_fitness_then_age():
    inds = [Individual(3, {}, 0, [1.0]), Individual(0, {}, 0), Individual(2, {}, 0, [2.0]),
            Individual(1, {}, 0, [1.0])]
    assert [i.uid for i in sorted(inds, key=rank_key)] == [2, 1, 3, 0]


def test_failed_evaluations_rank_worst_and_stay_out_of_hall_of_fame(tmp_path, tmpl):
    ev = FakeEvaluator(fail={0, 1, 2})
    evo = Evolution(make_cfg(tmp_path, size_hall_of_fame=20), tmpl)
    row = evo.step(ev)
    assert row.failures == 3
    assert sorted(i.uid for i in evo.population[-3:]) == [0, 1, 2]
    assert all(math.isnan(i.fitness) and i.failures == 1 for i in evo.population[-3:])
    assert not math.isnan(row.fitness_min) and row.fitness_min == min(i.fitness for i in evo.population[:7])
    for _ in range(3):
        evo.step(ev)
    hof = evo.hall_of_fame_json()["individuals"]
    assert hof and all(not math.isnan(e["fitness"]) for e in hof)
    assert not {0, 1, 2} & {e["uid"] for e in hof}


def test_all_failed_generation(tmp_path, tmpl):
    evo = Evolution(make_cfg(tmp_path), tmpl)
    row = evo.step(FakeEvaluator(fail=set(range(10))))
    assert row.failures == 10 and math.isnan(row.fitness_max) and math.isnan(row.fitness_std)
    assert evo.hall_of_fame_json()["individuals"] == []
    evo.step(FakeEvaluator())  # offspring evaluate fine: the run goes on
    assert evo.hall_of_fame


def test_hall_of_fame_sorted_and_sized(tmp_path, tmpl):
    evo = run(make_cfg(tmp_path, size_hall_of_fame=5), tmpl, 6)
    data = evo.hall_of_fame_json()
    assert data["format"] == "dse-hall-of-fame" and data["version"] == 1
    hof = data["individuals"]
    assert len(hof) == 5
    evidenced = [len(e["samples"]) >= evo.min_evals for e in hof]
    assert evidenced == sorted(evidenced, reverse=True)  # the well-sampled first, each group by fitness
    for group in (True, False):
        f = [e["fitness"] for e, ev in zip(hof, evidenced) if ev is group]
        assert f == sorted(f, reverse=True)
    assert all(hof[0]["fitness"] >= i.fitness for i in evo.population if len(i.samples) >= evo.min_evals)
    e = hof[0]
    assert set(e) == {"uid", "birth", "age", "fitness", "std", "num_evals", "samples", "failures", "genome"}
    assert e["num_evals"] == len(e["samples"]) + e["failures"]
    assert math.isclose(e["fitness"], sum(e["samples"]) / len(e["samples"]))
    genome_from_dict(e["genome"], evo.spec, "hall of fame")


def test_fitness_improves_on_the_fake_problem(tmp_path, tmpl):
    evo = run(make_cfg(tmp_path, num_generations=20, prob_mutation=0.8, num_population=12), tmpl, 21)
    assert evo.rows[-1].fitness_max > evo.rows[0].fitness_max + 1
    assert evo.done


def write_plugin(tmp_path: Path, reproduce: str) -> Path:
    path = tmp_path / "my_evolver.py"
    path.write_text(
        "import copy\nfrom dse_cli.config import config\n\nclass Evolver:\n"
        "    calls = []\n\n"
        "    def start_genome(self):\n"
        "        g = copy.deepcopy(config.start_genome)\n"
        "        g['meta'] = {'from': 'plugin'}\n"
        "        return g\n\n" + reproduce)
    return path


@pytest.mark.parametrize("reproduce", [
    "    def reproduce(self, genomes):\n        Evolver.calls.append(len(genomes))\n        return genomes[0]\n",
    "    def reproduce(self, *individuals):\n        Evolver.calls.append(len(individuals))\n"
    "        g = copy.deepcopy(individuals[1])\n"
    "        g['transitions'] = g['transitions'] * 3\n"  # over max_transitions: repaired
    "        return g\n",
])
def test_evolver_plugin(tmp_path, tmpl, reproduce):
    cfg = make_cfg(tmp_path, file_evolver=str(write_plugin(tmp_path, reproduce)))
    evolver = load_evolver(cfg)
    assert evolver is not None
    ev = FakeEvaluator()
    evo = run(cfg, tmpl, 3, evolver, ev)
    assert all(q.genome["meta"] == {"from": "plugin"} for q in ev.calls[0])
    assert type(evolver).calls == [2] * 10  # one child per call, from two parents
    for c in ev.calls:
        for q in c:
            assert len(q.genome["transitions"]) <= evo.spec.max_transitions


@pytest.mark.parametrize("body, words", [
    ("    def reproduce(self, genomes):\n        raise ValueError('boom')\n", ["reproduce", "ValueError", "boom"]),
    ("    def reproduce(self, genomes):\n        return 42\n", ["reproduce", "not a genome"]),
    ("    def reproduce(self, genomes):\n        return {'format': 'dse-fsm'}\n", ["reproduce", "invalid genome"]),
])
def test_broken_reproduce_names_file_and_method(tmp_path, tmpl, body, words):
    path = write_plugin(tmp_path, body)
    cfg = make_cfg(tmp_path, file_evolver=str(path))
    evo = Evolution(cfg, tmpl, load_evolver(cfg))
    evo.step(FakeEvaluator())
    with pytest.raises(PluginError) as err:
        evo.step(FakeEvaluator())
    assert str(path.name) in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_plugin_without_reproduce_or_failing_init(tmp_path):
    path = tmp_path / "evolver.py"
    path.write_text("class Evolver:\n    def start_genome(self):\n        return {}\n")
    with pytest.raises(PluginError, match=r"evolver\.py.*reproduce"):
        load_evolver(make_cfg(tmp_path, file_evolver=str(path)))
    bad = tmp_path / "bad_init.py"
    bad.write_text("class Evolver:\n    def __init__(self):\n        raise RuntimeError('no')\n")
    with pytest.raises(PluginError, match=r"bad_init\.py.*RuntimeError"):
        load_evolver(make_cfg(tmp_path, file_evolver=str(bad)))


def test_load_evolver_default_location(in_tmp):
    from dse_cli.plugins import discover

    assert load_evolver(make_cfg(in_tmp)) is None
    (in_tmp / "evolver.py").write_text("class Evolver:\n    def start_genome(self):\n        return {}\n\n"
                                       "    def reproduce(self, genomes):\n        return genomes[0]\n")
    assert load_evolver(make_cfg(in_tmp)) is None  # only what the configuration names is loaded ...
    cfg, found = discover(make_cfg(in_tmp))  # ... and ./evolver.py is named by the one discovery rule
    assert type(load_evolver(cfg)).__name__ == "Evolver" and "file_evolver" in found


def test_shipped_template_evolver_runs(tmp_path, tmpl, templates_dir):
    cfg = make_cfg(tmp_path, file_evolver=str(templates_dir / "evolver.py"), num_population=4)
    ev = FakeEvaluator()
    evo = run(cfg, tmpl, 3, load_evolver(cfg), ev)
    start = json.loads((templates_dir / "example_genome.json").read_text())
    # the scaffolded evolver evolves: generation 0 is varied, and so are the children
    assert len({json.dumps(q.genome, sort_keys=True) for q in ev.calls[0]}) > 1
    assert all(q.genome != start for q in ev.calls[0])
    assert len(evo.rows) == 3 and sum(r.distinct_genomes for r in evo.rows) > 3
    again = run(cfg, tmpl, 3, load_evolver(cfg), FakeEvaluator())  # the run's rng: reproducible
    assert [i.genome for i in again.population] == [i.genome for i in evo.population]


def test_hall_of_fame_entry_follows_a_re_evaluated_individual_that_then_dies():
    """A re-evaluation that lowers an individual's mean updates its hall-of-fame entry even when
    survivor selection then removes it from the population."""
    from dse_cli.records import DONE, EvalResult

    class Falling:
        counters = {"retries": 0, "restarts": 0, "timeouts": 0}

        def evaluate(self, requests):  # first evaluations score uid, re-evaluations score -100
            return [EvalResult(r.uid, r.index, DONE, float(r.uid) if r.index == 0 else -100.0) for r in requests]

    cfg = cfgmod.load(None, {"seed": 5, "num_population": 4, "num_re_eval": 1, "num_generations": 2,
                             "size_hall_of_fame": 3}, cwd=Path("/nonexistent"))
    evo = Evolution(cfg, load_template())
    evo.step(Falling())
    evo.step(Falling())
    for entry in evo.hall_of_fame_json()["individuals"]:
        assert entry["fitness"] == statistics.fmean(entry["samples"])
        assert -100.0 not in entry["samples"] or entry["num_evals"] == 2
    assert all(e["uid"] != 3 or e["num_evals"] == 2 for e in evo.hall_of_fame_json()["individuals"])


def test_an_evolver_plugin_draws_from_the_runs_rng(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evolver.py").write_text(
        "from dse_cli.config import config\n"
        "class Evolver:\n"
        "    def start_genome(self):\n"
        "        g = dict(config.start_genome)\n"
        "        g['start'] = self.rng.choice(sorted(g['states']))\n"
        "        return g\n"
        "    def reproduce(self, genomes):\n"
        "        return genomes[self.rng.randrange(len(genomes))]\n")

    def starts(seed):
        cfg = cfgmod.load(None, {"seed": seed, "num_population": 8, "file_evolver": "evolver.py"}, cwd=tmp_path)
        evo = Evolution(cfg, load_template(), load_evolver(cfg))
        return [evo._call_plugin("start_genome").start for _ in range(8)]

    assert starts(1) == starts(1) and starts(1) != starts(2)


def test_novelty_is_the_mean_distance_to_the_nearest_others():
    from dse_cli.evolution.ea import novelty

    points = [[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]]
    assert novelty(points, 1) == [5.0, 5.0, 5.0]
    assert novelty(points, 2) == [7.5, 5.0, 7.5]
    assert novelty(points, 10) == [7.5, 5.0, 7.5]  # fewer others than k: all of them
    assert novelty([[1.0, 2.0]], 3) == [0.0]
    assert novelty([[0.0, 0.0]], 1, archive=[[3.0, 4.0], [30.0, 40.0]]) == [5.0]  # the archive counts too


def _placed(uid: int, fitness: float, xy: list[float]) -> Individual:
    return Individual(uid, {}, 0, [fitness], end_samples=[xy])


def test_novelty_survival_keeps_the_best_and_the_one_that_went_elsewhere(tmp_path, tmpl):
    from dse_cli.evolution.selection import nsga2

    evo = Evolution(make_cfg(tmp_path, num_population=2, num_novelty_neighbours=2, mode_survival="novelty"), tmpl)
    # three robots end in one corner; the worst one (uid 3) got across the arena; uid 4 failed
    inds = [_placed(0, 5.0, [-1.0, 1.0]), _placed(1, 4.0, [-1.0, 1.1]), _placed(2, 3.0, [-1.1, 1.0]),
            _placed(3, 1.0, [1.5, -1.0]), Individual(4, {}, 0, [], failures=1)]
    survival = evo.survival
    survival.score(inds)
    assert survival.scores[3] > max(survival.scores[u] for u in (0, 1, 2)) and 4 not in survival.scores
    assert [i.uid for i in nsga2(inds, 2, survival.values)] == [0, 3]  # by fitness alone: 0, 1
    assert [i.uid for i in nsga2(inds, 5, survival.values)][-1] == 4  # no samples: last
    survival.archive_most_novel(inds[2:])  # the archive keeps the most novel newborn's end position
    assert evo.archive == [[1.5, -1.0]]
    survival.score(inds)  # now the archive is a neighbour of uid 3
    assert survival.scores[3] == pytest.approx(math.dist([1.5, -1.0], [-1.0, 1.0]) / 2)


def test_niches_keep_the_best_of_each_cell_before_the_runners_up_of_a_crowded_one():
    from dse_cli.evolution.ea import niches

    # four robots end in one corner cell; uid 4, the worst, got through to the other side
    crowd = [_placed(0, 5.0, [-1.5, 1.2]), _placed(1, 4.0, [-1.2, 1.5]), _placed(2, 3.0, [-1.9, 1.1]),
             _placed(3, 2.0, [-1.1, 1.9])]
    lone, failed = _placed(4, -30.0, [1.5, -1.0]), Individual(5, {}, 0, [], failures=1)
    inds = crowd + [lone, failed]
    assert [i.uid for i in niches(inds, 2, 1.0)] == [0, 4]  # by fitness alone: 0, 1
    assert [i.uid for i in niches(inds, 6, 1.0)] == [0, 4, 1, 2, 3, 5]  # the runners-up by fitness, then no sample
    near = _placed(7, -30.0, [-1.5, 1.9])  # as bad, but in the crowd's cell: fitness decides
    assert [i.uid for i in niches(crowd + [near], 2, 1.0)] == [0, 1]
    # the cell is that of the mean end position: uid 6 ended once where uid 4 did, but on average
    # in the crowd's cell, where it is now the best
    wanderer = Individual(6, {}, 0, [9.0, 2.0], end_samples=[[1.5, -1.0], [-4.5, 3.4]])
    assert [i.uid for i in niches(crowd + [lone, wanderer], 3, 1.0)] == [6, 4, 0]
    # cells are floor(x / size): -0.5 and 0.5 are two cells (int() would make them one)
    pair = [_placed(8, 2.0, [-0.5, 0.2]), _placed(9, 1.0, [0.5, 0.2]), _placed(10, 1.5, [-0.6, 0.3])]
    assert [i.uid for i in niches(pair, 2, 1.0)] == [8, 9]
    # an end position that is not finite (a physics blow-up) places nobody: such individuals come last
    broken = [_placed(11, 50.0, [math.nan, 0.0]), _placed(12, 40.0, [math.inf, 1.0])]
    assert [i.uid for i in niches(broken + [lone], 3, 1.0)] == [4, 11, 12]


def test_niche_survival_keeps_a_lone_explorer_that_fitness_survival_drops(tmp_path, tmpl):
    class Corner(FakeEvaluator):  # every robot ends in one cell, except uid 3's, which scores worst
        def evaluate(self, requests):
            return [dataclasses.replace(r, fitness=-100.0 if q.uid == 3 else r.fitness,
                                        end_xy_m=(1.5, -1.0) if q.uid == 3 else (-1.5, 1.0))
                    for q, r in zip(requests, super().evaluate(requests))]

    survivors = {}
    for mode in ("fitness", "niches"):
        evo = Evolution(make_cfg(tmp_path, mode_survival=mode, num_generations=3), tmpl)
        while not evo.done:
            evo.step(Corner())
        survivors[mode] = [i.uid for i in evo.population]
    assert 3 not in survivors["fitness"] and 3 in survivors["niches"]
    assert survivors["niches"][1] == 3  # the best of its cell, second only to the best of the crowd's


class PlacedEvaluator(FakeEvaluator):
    """FakeEvaluator's fitness, and an end position drawn from the evaluation's seed."""

    def evaluate(self, requests):
        return [dataclasses.replace(r, end_xy_m=((q.seed % 997) / 997.0, (q.seed % 991) / 991.0))
                for q, r in zip(requests, super().evaluate(requests))]


@pytest.mark.parametrize("mode", ["novelty", "niches"])
def test_novelty_and_niche_runs_resume_exactly(tmp_path, tmpl, mode):
    cfg = make_cfg(tmp_path, num_generations=6, mode_survival=mode, dist_niche=0.5)  # ends in [0, 1)²
    whole = Evolution(cfg, tmpl)
    while not whole.done:
        whole.step(PlacedEvaluator())
    assert len(whole.archive) == (7 if mode == "novelty" else 0)  # one per generation, generation 0 included
    half = Evolution(cfg, tmpl)
    for _ in range(3):
        half.step(PlacedEvaluator())
    resumed = Evolution(cfg, tmpl, state=json.loads(json.dumps(half.checkpoint(), sort_keys=True)))
    while not resumed.done:
        resumed.step(PlacedEvaluator())
    assert {**resumed.checkpoint(), "rows": None} == {**whole.checkpoint(), "rows": None}  # archive included
    assert comparable(resumed.rows) == comparable(whole.rows)  # the timing columns aside
    assert resumed.hall_of_fame_json() == whole.hall_of_fame_json()
    assert [i.uid for i in whole.population] != [i.uid for i in sorted(whole.population, key=rank_key)]


def test_a_resumed_run_keeps_the_order_of_each_genomes_states(tmp_path, tmpl):
    cfg = make_cfg(tmp_path, num_generations=8)
    whole = Evolution(cfg, tmpl)
    whole.step(FakeEvaluator())
    # a member whose states are not in name order (remove_state, then add_state, makes such genomes);
    # the operators' choices follow that order, and checkpoint.json is written with sorted keys
    old = whole.population[0]
    genome = {**old.genome, "states": dict(reversed(list(old.genome["states"].items())))}
    assert list(genome["states"]) != sorted(genome["states"])
    twin = whole._new(genome)
    twin.samples, twin.end_samples = list(old.samples), list(old.end_samples)
    whole.population[0] = twin
    resumed = Evolution(cfg, tmpl, state=json.loads(json.dumps(whole.checkpoint(), sort_keys=True)))
    assert list(resumed.population[0].genome["states"]) == list(genome["states"])
    assert [s.name for s in resumed._genome(resumed.population[0]).states] == list(genome["states"])
    assert json.dumps(resumed.checkpoint()) == json.dumps(whole.checkpoint())  # key order included
    while not whole.done:
        whole.step(FakeEvaluator())
        resumed.step(FakeEvaluator())
    assert json.dumps(resumed.hall_of_fame_json()) == json.dumps(whole.hall_of_fame_json())
    assert {**resumed.checkpoint(), "rows": None} == {**whole.checkpoint(), "rows": None}
    assert comparable(resumed.rows) == comparable(whole.rows)  # the timing columns aside


def test_novelty_archive_survives_a_checkpoint(tmp_path, tmpl):
    evo = Evolution(make_cfg(tmp_path, mode_survival="novelty"), tmpl)
    evo.step(FakeEvaluator())
    evo.archive = [[0.5, -0.25]]
    again = Evolution(make_cfg(tmp_path, mode_survival="novelty"), tmpl,
                      state=json.loads(json.dumps(evo.checkpoint())))
    assert again.archive == [[0.5, -0.25]] and again.checkpoint() == evo.checkpoint()


def test_a_checkpoint_of_an_older_dse_is_refused_with_one_line(tmp_path, tmpl):
    from dse_cli.errors import DseError

    evo = Evolution(make_cfg(tmp_path), tmpl)
    evo.step(FakeEvaluator())
    old = {**evo.checkpoint(), "version": 3}
    old.pop("novelty_archive")
    with pytest.raises(DseError, match="older dse .checkpoint version 3.*start a new run"):
        Evolution(make_cfg(tmp_path), tmpl, state=old)


def test_stats_count_failures_by_status(tmp_path, tmpl):
    class Mixed(FakeEvaluator):
        def evaluate(self, requests):
            ends = [FAIL, TIMEOUT, CRASH, CRASH]
            return [EvalResult(r.uid, r.index, ends[k], message="injected") if k < len(ends) else
                    EvalResult(r.uid, r.index, DONE, 1.0) for k, r in enumerate(requests)]

    row = Evolution(make_cfg(tmp_path), tmpl).step(Mixed())
    assert (row.failures, row.failures_fail, row.failures_timeout, row.failures_crash) == (4, 1, 1, 2)


def test_ask_and_tell_guard_their_order(tmp_path, tmpl):
    """As pyribs' schedulers: tell() without ask(), or ask() twice, is a bug of the caller, said at once."""
    evo = Evolution(make_cfg(tmp_path, num_population=4), tmpl)
    with pytest.raises(RuntimeError, match=r"tell\(\) called without ask\(\)"):
        evo.tell([])
    requests = evo.ask()
    with pytest.raises(RuntimeError, match=r"ask\(\) called twice"):
        evo.ask()
    row = evo.tell(FakeEvaluator().evaluate(requests))
    assert row.generation == 0 and row.evaluations == len(requests) == 4 and evo.generation == 1
    with pytest.raises(RuntimeError, match=r"tell\(\) called without ask\(\)"):
        evo.tell(FakeEvaluator().evaluate(requests))  # told once per ask
    assert evo.generation == 1


def test_ask_tell_is_the_same_run_as_step(tmp_path, tmpl):
    """A loop of ask, evaluate, tell gives the same generations as step(): same requests, same rows."""
    stepped, asked = (Evolution(make_cfg(tmp_path, num_population=6, num_generations=4), tmpl) for _ in range(2))
    for _ in range(4):
        stepped.step(FakeEvaluator())
        asked.tell(FakeEvaluator().evaluate(asked.ask()), {"retries": 1})  # what step() counts
    strip = [dict(vars(r), wall_s=0, evals_per_s=0) for r in stepped.rows]
    assert strip == [dict(vars(r), wall_s=0, evals_per_s=0) for r in asked.rows]
    assert stepped.hall_of_fame_json() == asked.hall_of_fame_json()
