"""The evolutionary-algorithm loop (ask/tell): a (μ+λ) generational EA over FSM genomes.

The loop never touches processes or physics: each generation it hands a list of EvalRequest to an
``Evaluator`` and is told the EvalResults back, in request order.

* Generation 0 creates ``num_population`` individuals (the evolver plug-in's ``start_genome()``, or
  random genomes) and evaluates each once.
* Every later generation breeds ``round(ratio_offspring * num_population)`` offspring from parents
  chosen by tournament selection (size ``num_tournament``), re-evaluates ``num_re_eval`` members of the
  current population, and keeps the best ``num_population`` of population + offspring.
* Re-evaluation rule (the original's "based on fitness and genome age"): the members with the fewest
  evaluations come first, then the best mean fitness, then the oldest (smallest uid).
* Fitness of an individual is the mean of its valid samples; a failed evaluation (FAIL, NaN fitness)
  adds no sample but counts as a failure. An individual without a sample has NaN fitness, ranks worst
  and never enters the hall of fame. Ranking is a total order: valid before NaN, higher mean first,
  then smaller uid (older) first.
* One ``random.Random(seed)`` drives all variation and selection; its state is in the checkpoint, so a
  resumed run continues exactly as an uninterrupted one. Each request carries
  ``derive_seed(seed, uid, index)``.

Multi-objective runs (``objectives = "distance,collision_time"``, names from the fitness's OBJECTIVES):
* An individual keeps one objective vector per valid evaluation (``objective_samples``); its objective
  vector is the per-objective mean. A FAIL (or a result without every objective) adds no sample.
* Survivor selection is NSGA-II (``deap.tools.selNSGA2``: Pareto fronts, then crowding distance) over
  the individuals with samples; those without rank worst, after them, by uid. The population is kept
  in NSGA-II order (front, then larger crowding distance within the population, then uid); parents are
  chosen by tournament (``num_tournament``, 2 = binary) on that order with the run's rng. Re-evaluation:
  fewest evaluations first, then that order.
* stats.csv: the fitness_* columns stay the fitness function's own scalar value (mean of ``samples``)
  over the population; best_* is the population member best in the first objective (ties: the next
  objectives, then uid); extra columns NAME_min, NAME_max, NAME_mean per objective and the hypervolume
  of the population's objective vectors against ``hv_reference``.
* hall_of_fame.json is the Pareto front of every individual seen (one per distinct objective vector,
  the oldest), best in the first objective first.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import random
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from deap import base, tools
from deap.tools.emo import assignCrowdingDist

from .config import Config, objective_names
from .errors import DseError, GenomeError, PluginError
from .evaluate import derive_seed, fitness_factory
from .genome import Genome, GenomeSpec, genome_from_dict, genome_to_dict, operators
from .pareto import Objectives, front_indices, front_order_key, is_finite, objective_columns, resolve_objectives
from .plugins import find_class, load_module
from .records import DONE, EvalRequest, EvalResult, StatsRow
from .template import Template

CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "dse-evolution-checkpoint", 1
HALL_OF_FAME_FORMAT, HALL_OF_FAME_VERSION = "dse-hall-of-fame", 1
COUNTERS = ("retries", "restarts", "timeouts")


# NSGA-II fitness (plain base.Fitness subclasses, never creator): all maximised, "min" objectives negated
class Fitness1(base.Fitness):
    weights = (1.0,)


class Fitness2(base.Fitness):
    weights = (1.0,) * 2


class Fitness3(base.Fitness):
    weights = (1.0,) * 3


class Fitness4(base.Fitness):
    weights = (1.0,) * 4


class Fitness5(base.Fitness):
    weights = (1.0,) * 5


NSGA_FITNESS: dict[int, type[base.Fitness]] = {1: Fitness1, 2: Fitness2, 3: Fitness3, 4: Fitness4, 5: Fitness5}


class Evaluator(Protocol):
    counters: dict[str, int]  # cumulative "retries", "restarts", "timeouts"

    def evaluate(self, requests: list[EvalRequest]) -> list[EvalResult]:
        """One result per request, in request order."""
        ...


def effective_spec(cfg: Config, tmpl: Template) -> GenomeSpec:
    """The template's genome spec with the config's non-None limits applied."""
    changes = {k: getattr(cfg, k) for k in ("max_transitions", "max_transitions_same", "enable_long_bool")
               if getattr(cfg, k) is not None}
    return dataclasses.replace(tmpl.spec, **changes)


def creation_count(cfg: Config, tmpl: Template) -> int:
    """Transitions of a newly created genome."""
    return cfg.num_transitions_creation if cfg.num_transitions_creation is not None else tmpl.num_transitions_creation


@dataclass
class Individual:
    uid: int
    genome: dict[str, Any]
    birth: int
    samples: list[float] = field(default_factory=list)
    failures: int = 0
    age: int = 0
    objective_samples: list[list[float]] = field(default_factory=list)  # one vector per valid evaluation

    @property
    def fitness(self) -> float:
        return statistics.fmean(self.samples) if self.samples else math.nan

    @property
    def objective_means(self) -> list[float]:
        """The per-objective mean of the objective samples (empty without samples)."""
        return [statistics.fmean(col) for col in zip(*self.objective_samples)]

    @property
    def num_evals(self) -> int:
        return len(self.samples) + self.failures

    def copy(self) -> Individual:
        return dataclasses.replace(self, samples=list(self.samples),
                                   objective_samples=[list(v) for v in self.objective_samples])


def rank_key(ind: Individual) -> tuple[int, float, int]:
    """Sort key, best first: a valid fitness before NaN, higher mean first, then older (smaller uid)."""
    f = ind.fitness
    return (1, 0.0, ind.uid) if math.isnan(f) else (0, -f, ind.uid)


def re_eval_key(ind: Individual) -> tuple[int, tuple[int, float, int]]:
    """Who is re-evaluated first: fewest evaluations, then best mean fitness, then oldest."""
    return (ind.num_evals, rank_key(ind))


class _Ranked:
    """An individual as DEAP's NSGA-II sees it: its objective means, "min" ones negated, as fitness."""

    def __init__(self, ind: Individual, signs: tuple[float, ...]) -> None:
        self.ind = ind
        self.fitness = NSGA_FITNESS[len(signs)]([s * v for s, v in zip(signs, ind.objective_means)])


def _rng_to_json(state: tuple) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _rng_from_json(data: list) -> tuple:
    version, internal, gauss = data
    return (version, tuple(internal), gauss)


def load_evolver(cfg: Config) -> object | None:
    """The user's Evolver: cfg.file_evolver, else ./evolver.py when present, else None (built-in operators)."""
    if cfg.file_evolver:
        path = Path(cfg.file_evolver)
    elif Path("evolver.py").is_file():
        path = Path("evolver.py")
    else:
        return None
    module = load_module(path, "evolver")
    cls = find_class(module, path, object, "Evolver", "evolver")
    try:
        evolver = cls()
    except Exception as exc:
        raise PluginError(f"{path}: Evolver(): {type(exc).__name__}: {exc}") from None
    for method in ("start_genome", "reproduce"):
        if not callable(getattr(evolver, method, None)):
            raise PluginError(f"{path}: class Evolver has no method {method}(); it needs start_genome() and "
                              "reproduce(genomes)")
    return evolver


class Evolution:
    def __init__(self, cfg: Config, tmpl: Template, evolver: object | None = None,
                 state: dict[str, Any] | None = None) -> None:
        self.cfg, self.tmpl, self.evolver = cfg, tmpl, evolver
        self.spec = effective_spec(cfg, tmpl)
        # plug-in genomes are parsed against this, then repaired into the real limits
        self._loose_spec = dataclasses.replace(self.spec, max_transitions=10**9, max_transitions_same=10**9,
                                               max_states=10**9)
        self.rng = random.Random()
        self.population: list[Individual] = []
        self.hall_of_fame: list[Individual] = []
        self.rows: list[StatsRow] = []
        self.objectives: Objectives | None = None
        if objective_names(cfg):
            maker, source = fitness_factory(cfg, tmpl)
            self.objectives = resolve_objectives(cfg, dict(getattr(maker, "OBJECTIVES", {})), source)
        if state is None:
            if cfg.seed < 0:
                raise ValueError("Evolution needs a resolved run seed (cfg.seed >= 0)")
            self.seed, self.generation, self.next_uid = cfg.seed, 0, 0
            self.rng.seed(cfg.seed)
        else:
            self._restore(state)
        if evolver is not None:  # the run's own random.Random: seeded by --seed, kept in the checkpoint
            try:
                evolver.rng = self.rng  # type: ignore[attr-defined]
            except AttributeError:  # a class with __slots__ and no rng: it cannot draw reproducibly
                pass

    @property
    def done(self) -> bool:
        return self.generation > self.cfg.num_generations

    # --- checkpoints
    def checkpoint(self) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "seed": self.seed,
                "generation": self.generation, "next_uid": self.next_uid,
                "rng_state": _rng_to_json(self.rng.getstate()),
                "population": [dataclasses.asdict(i) for i in self.population],
                "hall_of_fame": [dataclasses.asdict(i) for i in self.hall_of_fame],
                "rows": [dataclasses.asdict(r) for r in self.rows]}

    def _restore(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT \
                or state.get("version") != CHECKPOINT_VERSION:
            raise DseError(f'checkpoint.json: expected "format": "{CHECKPOINT_FORMAT}" and "version": '
                           f"{CHECKPOINT_VERSION}")
        try:
            self.seed, self.generation, self.next_uid = state["seed"], state["generation"], state["next_uid"]
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in (self.seed, self.generation,
                                                                                 self.next_uid)):
                raise ValueError("seed, generation and next_uid must be whole numbers")
            self.rng.setstate(_rng_from_json(state["rng_state"]))
            self.population = [Individual(**d) for d in state["population"]]
            self.hall_of_fame = [Individual(**d) for d in state["hall_of_fame"]]
            self.rows = [StatsRow(**d) for d in state["rows"]]
            if self.generation > 0 and not self.population:
                raise ValueError("the population is empty")
            for ind in self.population:
                genome_from_dict(ind.genome, self.spec, f"individual {ind.uid}")
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, DseError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
            raise DseError(f"checkpoint.json is damaged ({what}); it cannot be resumed") from None

    # --- genomes
    def _plugin_name(self, method: str) -> str:
        try:
            where = inspect.getfile(type(self.evolver))
        except (TypeError, OSError):
            where = type(self.evolver).__module__
        return f"{where}: Evolver.{method}()"

    def _plugin_genome(self, value: object, method: str) -> dict[str, Any]:
        """A plug-in's genome (dict or Genome), validated and repaired into the spec's limits."""
        if not isinstance(value, (dict, Genome)):
            raise PluginError(f"{self._plugin_name(method)} returned {type(value).__name__}, not a genome "
                              "(a genome dict or a dse_cli.genome.Genome)")
        try:
            g = genome_from_dict(genome_to_dict(value) if isinstance(value, Genome) else value,
                                 self._loose_spec, "genome")
        except GenomeError as exc:
            raise PluginError(f"{self._plugin_name(method)} returned an invalid genome: {exc}") from None
        return genome_to_dict(operators.repair(g, self.spec, self.rng, self.cfg.mode_genome_repair))

    def _call_plugin(self, method: str, *args: Any) -> dict[str, Any]:
        assert self.evolver is not None
        fn = getattr(self.evolver, method)
        try:
            if method == "reproduce" and not any(p.kind is inspect.Parameter.VAR_POSITIONAL
                                                 for p in inspect.signature(fn).parameters.values()):
                value = fn(list(args))
            else:
                value = fn(*args)
        except DseError:
            raise
        except Exception as exc:
            raise PluginError(f"{self._plugin_name(method)} raised {type(exc).__name__}: {exc}") from None
        return self._plugin_genome(value, method)

    def _new(self, genome: dict[str, Any]) -> Individual:
        ind = Individual(self.next_uid, genome, self.generation)
        self.next_uid += 1
        return ind

    def _tournament(self) -> Individual:
        drawn = [self.rng.choice(self.population) for _ in range(self.cfg.num_tournament)]
        if self.objectives is not None:  # the population is in NSGA-II order: the earliest wins
            position = {id(ind): k for k, ind in enumerate(self.population)}
            return min(drawn, key=lambda ind: position[id(ind)])
        return min(drawn, key=rank_key)

    def _offspring(self) -> list[Individual]:
        cfg, spec, rng = self.cfg, self.spec, self.rng
        n_off = round(cfg.ratio_offspring * cfg.num_population)
        children: list[dict[str, Any]] = []
        while len(children) < n_off:
            a, b = self._tournament(), self._tournament()
            if self.evolver is not None:
                children.append(self._call_plugin("reproduce", _copy(a.genome), _copy(b.genome)))
                continue
            g1 = genome_from_dict(a.genome, spec, f"individual {a.uid}")
            g2 = genome_from_dict(b.genome, spec, f"individual {b.uid}")
            if rng.random() < cfg.prob_crossover:
                g1, g2 = operators.crossover(g1, g2, spec, rng, cfg.mode_genome_repair)
            for g in (g1, g2):
                if rng.random() < cfg.prob_mutation:
                    g = operators.mutate(g, spec, rng, cfg.ratio_mutation_atomic)
                children.append(genome_to_dict(operators.repair(g, spec, rng, cfg.mode_genome_repair)))
        return [self._new(g) for g in children[:n_off]]

    # --- one generation
    def step(self, evaluator: Evaluator) -> StatsRow:
        t0 = time.perf_counter()
        before = {k: evaluator.counters.get(k, 0) for k in COUNTERS}
        cfg = self.cfg
        if self.generation == 0:
            if self.evolver is not None:
                genomes = [self._call_plugin("start_genome") for _ in range(cfg.num_population)]
            else:
                n = creation_count(cfg, self.tmpl)
                genomes = [genome_to_dict(operators.create(self.spec, self.rng, n)) for _ in range(cfg.num_population)]
            offspring, re_eval = [self._new(g) for g in genomes], []
        else:
            offspring = self._offspring()
            order = re_eval_key if self.objectives is None else (lambda i: i.num_evals)  # stable: NSGA-II order
            re_eval = sorted(self.population, key=order)[:cfg.num_re_eval]
        bots = cfg.num_bots if cfg.eval_mode == "swarm" else 1
        requests = [EvalRequest(i.uid, i.genome, derive_seed(self.seed, i.uid, 0), 0, bots) for i in offspring]
        requests += [EvalRequest(i.uid, i.genome, derive_seed(self.seed, i.uid, i.num_evals), i.num_evals, bots)
                     for i in re_eval]
        results = evaluator.evaluate(requests) if requests else []
        if len(results) != len(requests) or any((r.uid, r.index) != (q.uid, q.index)
                                                for r, q in zip(results, requests)):
            raise RuntimeError("evaluator returned results that do not match the requests in order")
        by_uid = {i.uid: i for i in offspring + re_eval}
        failures = 0
        for r in results:
            ind = by_uid[r.uid]
            vector = [r.objectives.get(n, math.nan) for n in self.objectives.names] if self.objectives else []
            if r.status == DONE and not math.isnan(r.fitness) and is_finite(vector):
                ind.samples.append(float(r.fitness))
                if self.objectives:
                    ind.objective_samples.append([float(v) for v in vector])
            else:
                ind.failures += 1
                failures += 1
        newborn = {i.uid for i in offspring}
        candidates = self.population + offspring
        if self.objectives is not None:
            survivors = self._nsga2(candidates, cfg.num_population)
        else:
            survivors = sorted(candidates, key=rank_key)[:cfg.num_population]
        for ind in survivors:
            if ind.uid not in newborn:
                ind.age += 1
        # the hall of fame sees every candidate (re-evaluated losers too), with the survivors' new ages
        if self.objectives is not None:
            self._update_front(candidates)
        else:
            self._update_hall_of_fame(candidates)
        self.population = survivors
        row = self._row(len(requests), len(re_eval), failures,
                        {k: evaluator.counters.get(k, 0) - before[k] for k in COUNTERS}, time.perf_counter() - t0)
        self.rows.append(row)
        self.generation += 1
        return row

    def _update_hall_of_fame(self, seen: list[Individual]) -> None:
        entries = {i.uid: i for i in self.hall_of_fame}
        entries.update({i.uid: i.copy() for i in seen if not math.isnan(i.fitness)})
        self.hall_of_fame = sorted(entries.values(), key=rank_key)[:self.cfg.size_hall_of_fame]

    # --- multi-objective
    def _nsga2(self, candidates: list[Individual], k: int) -> list[Individual]:
        """NSGA-II survivors among those with samples, in NSGA-II order; those without samples last."""
        assert self.objectives is not None
        valid = [i for i in candidates if i.objective_samples]
        invalid = sorted((i for i in candidates if not i.objective_samples), key=lambda i: i.uid)
        ranked = [_Ranked(i, self.objectives.signs) for i in valid]
        chosen = [r.ind for r in tools.selNSGA2(ranked, min(k, len(valid)))] if valid and k else []
        return self._nsga2_order(chosen) + invalid[:k - len(chosen)]

    def _nsga2_order(self, inds: list[Individual]) -> list[Individual]:
        """Sorted by Pareto front, then larger crowding distance (within `inds`), then uid."""
        assert self.objectives is not None
        ranked = [_Ranked(i, self.objectives.signs) for i in inds]
        order: dict[int, tuple[int, float, int]] = {}
        for f, front in enumerate(tools.sortNondominated(ranked, len(ranked))):
            assignCrowdingDist(front)
            for r in front:
                order[r.ind.uid] = (f, -r.fitness.crowding_dist, r.ind.uid)
        return sorted(inds, key=lambda i: order[i.uid])

    def _update_front(self, seen: list[Individual]) -> None:
        """The hall of fame: the Pareto front of all seen (one per distinct objective vector, the oldest)."""
        assert self.objectives is not None
        entries = {i.uid: i for i in self.hall_of_fame}
        entries.update({i.uid: i.copy() for i in seen if i.objective_samples})
        pool = sorted(entries.values(), key=lambda i: i.uid)
        front = [pool[k] for k in front_indices([i.objective_means for i in pool], self.objectives.directions)]
        self.hall_of_fame = sorted(front, key=self._front_key)

    def _front_key(self, ind: Individual) -> tuple[float | int, ...]:
        assert self.objectives is not None
        return front_order_key(ind.objective_means, self.objectives.signs, ind.uid)

    def _row(self, evaluations: int, re_evaluations: int, failures: int, counters: dict[str, int],
             wall_s: float) -> StatsRow:
        values = [i.fitness for i in self.population if not math.isnan(i.fitness)]
        nan = math.nan
        best, extra = self.population[0], {}
        if self.objectives is not None:
            valid = [i for i in self.population if i.objective_samples]
            best = min(valid, key=self._front_key) if valid else best
            extra = objective_columns([i.objective_means for i in valid], self.objectives)
        return StatsRow(
            generation=self.generation, evaluations=evaluations, re_evaluations=re_evaluations, failures=failures,
            retries=counters["retries"], restarts=counters["restarts"], timeouts=counters["timeouts"],
            fitness_min=min(values) if values else nan, fitness_max=max(values) if values else nan,
            fitness_mean=statistics.fmean(values) if values else nan,
            fitness_std=statistics.pstdev(values) if values else nan,
            fitness_median=statistics.median(values) if values else nan,
            best_uid=best.uid, best_age=best.age, best_num_evals=best.num_evals,
            wall_s=wall_s, evals_per_s=evaluations / wall_s if wall_s > 0 else 0.0, extra=extra)

    def hall_of_fame_json(self) -> dict[str, Any]:
        """Single objective: the best size_hall_of_fame. Multi-objective: the Pareto front, with the run's
        objectives (name: direction) and, per entry, its objective means and samples."""
        obj = self.objectives
        head: dict[str, Any] = {"format": HALL_OF_FAME_FORMAT, "version": HALL_OF_FAME_VERSION}
        if obj is not None:
            head["objectives"] = dict(zip(obj.names, obj.directions))
            head["hv_reference"] = list(obj.reference)
        entries = []
        for i in self.hall_of_fame:
            e = {"uid": i.uid, "birth": i.birth, "age": i.age, "fitness": i.fitness,
                 "std": statistics.pstdev(i.samples) if i.samples else 0.0, "num_evals": i.num_evals,
                 "samples": list(i.samples), "failures": i.failures}
            if obj is not None:
                e["objectives"] = dict(zip(obj.names, i.objective_means))
                e["objective_samples"] = [list(v) for v in i.objective_samples]
            entries.append({**e, "genome": _copy(i.genome)})
        return {**head, "individuals": entries}


def _copy(genome: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of a genome dict (plain JSON data), so plug-ins cannot change the population's."""
    return copy.deepcopy(genome)
