"""The evolutionary-algorithm loop (ask/tell): a (μ+λ) generational EA over FSM genomes.

The loop never touches processes or physics: each generation it hands a list of EvalRequest to an
``Evaluator`` and is told the EvalResults back, in request order.

* Generation 0 creates ``num_population`` individuals (the evolver plug-in's ``start_genome()``, or
  random genomes) and evaluates each once.
* Every later generation breeds ``round(ratio_offspring * num_population)`` offspring from parents
  chosen by tournament selection (size ``num_tournament``), re-evaluates ``num_re_eval`` members of the
  current population, and keeps ``num_population`` of population + offspring:
  - ``mode_survival = "fitness"`` (the original's; the default of dse 0.5–0.6): the best by mean fitness
    (rank_key);
  - ``mode_survival = "novelty"`` (the default of dse 0.4): NSGA-II (``deap.tools.selNSGA2``) over two values to
    maximise, the mean fitness and the *novelty* of where the robot ends (the mean of its samples' end
    positions ``EvalResult.end_xy_m``): the mean distance to its ``num_novelty_neighbours`` nearest
    among the candidates' and the archive's end positions. Each generation the archive gains the end
    position of the most novel newborn (ties: smaller uid); it is in the checkpoint. The best by
    fitness is always on the first front at an extreme, so it always survives. The population is kept
    in NSGA-II order and tournaments pick the earliest drawn, as in multi-objective runs (where
    mode_survival does not apply).
  - ``mode_survival = "niches"``: local competition over where the robot ends. The plane is cut into
    square cells ``dist_niche`` wide; a candidate belongs to the cell of its mean end position. The
    best of each cell (by rank_key) survive first, in rank_key order, then the second best of each
    cell, and so on, until there are ``num_population``; candidates without an end position come last.
    So the one robot that got somewhere new (through a gate, say) survives while its fitness is still
    below the crowd's, and its line can improve there, while the best candidate (with an end position)
    is always the first survivor. The population is kept in that order and tournaments pick the earliest drawn,
    so a cell's best is a likelier parent than the runners-up of a crowded cell.
* Mutation may add a new start state (``enable_start_mutation``: the altering mutation
  ``add_start_state``, a manoeuvre before the old machine takes over; see genome.operators).
* Clones: a child (or a generation-0 genome) whose canonical form (dse_cli.genome.canonical) equals a
  population member's, or an earlier child's of the same generation, is not a new individual. With
  ``mode_clone = "mutate"`` (the default) a bred child that is one is first mutated again, up to
  ``num_clone_mutations`` times, until it is a new machine; a clone that remains (or any, with
  ``"sample"``) is one more sample of that individual (``clones_merged`` in stats.csv).
* Re-evaluation rule (the original's "based on fitness and genome age"): the ``num_re_eval`` members
  with the highest upper confidence bound of their mean, whose bonus grows with age and shrinks with
  samples (dse_cli.evolution.ranking.choose_re_eval).
* The hall of fame and the best of a generation rank by evidence: fewer than
  ``min_evals_hall_of_fame`` valid samples rank after every individual that has them.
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
import math
import random
import statistics
import time
from dataclasses import dataclass
from typing import Any, Protocol

from ..config import Config, objective_names
from ..errors import DseError
from ..genome import Genome, GenomeSpec, genome_from_dict, genome_to_dict, operators
from ..genome.canonical import canonical_key
from ..plugins import call_evolver, fitness_factory, load_evolver
from ..records import CRASH, DONE, FAIL, HALL_OF_FAME_COLUMNS, TIMEOUT, EvalRequest, EvalResult, StatsRow
from ..seeds import derive_seed
from ..template import Template
from .pareto import Objectives, front_indices, front_order_key, is_finite, objective_columns, resolve_objectives
from .ranking import Individual, choose_re_eval, default_min_evals, evidence_key, rank_key
from .selection import ByNovelty, Selector, niches, novelty, selector

__all__ = ["Evolution", "Evaluator", "GenerationRecord", "Individual", "creation_count", "effective_spec",
           "load_evolver", "niches", "novelty", "rank_key"]

GenerationRecord = StatsRow  # what tell() returns: the generation's row of stats.csv

CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "dse-evolution-checkpoint", 4
HALL_OF_FAME_FORMAT, HALL_OF_FAME_VERSION = "dse-hall-of-fame", 1
COUNTERS = ("retries", "restarts", "timeouts")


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


@dataclass(frozen=True)
class _Asked:
    """A generation asked for: when, who is evaluated and the requests, until tell()."""

    t0: float
    offspring: list[Individual]
    clones: list[Individual]
    re_eval: list[Individual]
    requests: list[EvalRequest]


def _in_order(ind: Individual) -> dict[str, Any]:
    """The individual's genome dict with its states in state_order (when it names exactly them)."""
    states = ind.genome.get("states") if isinstance(ind.genome, dict) else None
    if not isinstance(states, dict) or sorted(ind.state_order) != sorted(states):
        return ind.genome
    return {**ind.genome, "states": {name: states[name] for name in ind.state_order}}


def _rng_to_json(state: tuple) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]


def _rng_from_json(data: list) -> tuple:
    version, internal, gauss = data
    return (version, tuple(internal), gauss)


class Evolution:
    def __init__(self, cfg: Config, tmpl: Template, evolver: object | None = None,
                 state: dict[str, Any] | None = None, fitness: tuple[Any, str] | None = None) -> None:
        """`fitness`: the run's fitness maker and its source, as assembly.prepare loaded it (so a plug-in
        is loaded once); None: chosen here from cfg (plugins.fitness_factory)."""
        self.cfg, self.tmpl, self.evolver = cfg, tmpl, evolver
        self.spec = effective_spec(cfg, tmpl)
        # plug-in genomes are parsed against this, then repaired into the real limits
        self._loose_spec = dataclasses.replace(self.spec, max_transitions=10**9, max_transitions_same=10**9,
                                               max_states=10**9)
        self.rng = random.Random()
        self.population: list[Individual] = []
        self.hall_of_fame: list[Individual] = []
        self.rows: list[StatsRow] = []
        # each living individual's genome parsed once, and its canonical form, by uid: a genome dict never
        # changes, so these stand for genome_from_dict(ind.genome) and its canonical_key (dropped with the
        # individual); parsing and canonicalising again every generation was most of the EA's own work
        self._genomes: dict[int, Genome] = {}
        self._keys: dict[int, str] = {}
        # statistics.variance and pstdev of an individual's samples, by (name, uid, number of samples):
        # samples are only ever appended, so these name the same list of values
        self._spread: dict[tuple[str, int, int], float] = {}
        self.objectives: Objectives | None = None
        if objective_names(cfg):
            maker, source = fitness if fitness is not None else fitness_factory(cfg, tmpl)
            self.objectives = resolve_objectives(cfg, dict(getattr(maker, "OBJECTIVES", {})), source)
        self.survival: Selector = selector(cfg, self.objectives)
        # mode_survival = novelty: end positions kept for novelty (the selector's own list; in the checkpoint)
        self.archive: list[list[float]] = self.survival.archive if isinstance(self.survival, ByNovelty) else []
        self._asked: _Asked | None = None  # the generation asked for and not yet told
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
                # the fields as they are (plain data): what dataclasses.asdict gives without its deep copy,
                # which cost more than the rest of writing a generation's files
                "population": [dict(vars(i)) for i in self.population],
                "hall_of_fame": [dict(vars(i)) for i in self.hall_of_fame],
                "novelty_archive": [list(p) for p in self.archive],
                "rows": [dict(vars(r)) for r in self.rows]}

    def _restore(self, state: dict[str, Any]) -> None:
        if isinstance(state, dict) and state.get("format") == CHECKPOINT_FORMAT \
                and isinstance(state.get("version"), int) and state["version"] < CHECKPOINT_VERSION:
            raise DseError(f"checkpoint.json: written by an older dse (checkpoint version {state['version']}, "
                           f"this dse writes {CHECKPOINT_VERSION}), whose evolution rules differ; "
                           "a resume would not continue the same run: start a new run")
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
            self.rows = [StatsRow(**{**HALL_OF_FAME_COLUMNS, **d}) for d in state["rows"]]
            self.archive[:] = [[float(v) for v in p] for p in state["novelty_archive"]]
            if self.generation > 0 and not self.population:
                raise ValueError("the population is empty")
            # the checkpoint stores its objects with sorted keys: each genome gets back the order of its
            # states (state_order; the operators' choices depend on it) and the key order genome_to_dict
            # writes, so that a resumed run continues exactly and writes the same bytes
            for ind in self.population:
                self._genomes[ind.uid] = genome_from_dict(_in_order(ind), self.spec, f"individual {ind.uid}")
                ind.genome = genome_to_dict(self._genomes[ind.uid])
            for ind in self.hall_of_fame:
                ind.genome = genome_to_dict(genome_from_dict(_in_order(ind), self._loose_spec, f"individual {ind.uid}"))
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, DseError) as exc:
            what = f"missing key {exc}" if isinstance(exc, KeyError) else str(exc)
            raise DseError(f"checkpoint.json is damaged ({what}); it cannot be resumed") from None

    # --- genomes
    def _call_plugin(self, method: str, *args: Any) -> Genome:
        """The evolver plug-in's genome, validated and repaired into the spec's limits."""
        g = call_evolver(self.evolver, method, args, self._loose_spec)
        return operators.repair(g, self.spec, self.rng, self.cfg.mode_genome_repair)

    def _new(self, genome: dict[str, Any]) -> Individual:
        ind = Individual(self.next_uid, genome, self.generation, state_order=list(genome.get("states", {})))
        self.next_uid += 1
        return ind

    def _tournament(self, position: dict[int, int] | None) -> Individual:
        drawn = [self.rng.choice(self.population) for _ in range(self.cfg.num_tournament)]
        if position is not None:  # the population is in NSGA-II (or niches) order: the earliest wins
            return min(drawn, key=lambda ind: position[id(ind)])
        return min(drawn, key=rank_key)

    def _offspring(self) -> list[tuple[Genome, str | None]]:
        """This generation's children, each with its canonical form when it is known already."""
        cfg, spec, rng = self.cfg, self.spec, self.rng
        n_off = round(cfg.ratio_offspring * cfg.num_population)
        children: list[tuple[Genome, str | None]] = []
        seen = {self._key(i) for i in self.population}
        position = {id(ind): k for k, ind in enumerate(self.population)} if self.survival.ordered else None
        while len(children) < n_off:
            a, b = self._tournament(position), self._tournament(position)
            if self.evolver is not None:
                children.append((self._call_plugin("reproduce", _copy(a.genome), _copy(b.genome)), None))
                continue
            g1, g2 = self._genome(a), self._genome(b)
            if rng.random() < cfg.prob_crossover:
                g1, g2 = operators.crossover(g1, g2, spec, rng, cfg.mode_genome_repair)
            for g in (g1, g2):
                if rng.random() < cfg.prob_mutation:
                    g = operators.mutate(g, spec, rng, cfg.ratio_mutation_atomic, cfg.enable_start_mutation)
                g = operators.repair(g, spec, rng, cfg.mode_genome_repair)
                key = None
                if cfg.mode_clone == "mutate":
                    g, key = self._unclone(g, seen)
                children.append((g, key))
        return children[:n_off]

    def _unclone(self, g: Genome, seen: set[str]) -> tuple[Genome, str]:
        """mode_clone = mutate: a child that is the same machine as a member or an earlier child is
        mutated again (each time from the last try) until it is a new machine, at most
        num_clone_mutations times; `seen` gains its canonical form. Returns it and its canonical form."""
        key = canonical_key(g)
        for _ in range(self.cfg.num_clone_mutations):
            if key not in seen:
                break
            g = operators.repair(operators.mutate(g, self.spec, self.rng, self.cfg.ratio_mutation_atomic,
                                                    self.cfg.enable_start_mutation),
                                 self.spec, self.rng, self.cfg.mode_genome_repair)
            key = canonical_key(g)
        seen.add(key)
        return g, key

    def _memo(self, name: str, ind: Individual, fn: Any) -> float:
        key = (name, ind.uid, len(ind.samples))
        if key not in self._spread:
            self._spread[key] = fn(ind.samples)
        return self._spread[key]

    def _variance(self, ind: Individual) -> float:
        return self._memo("variance", ind, statistics.variance)

    def _std(self, ind: Individual) -> float:
        return self._memo("pstdev", ind, statistics.pstdev) if ind.samples else 0.0

    def _genome(self, ind: Individual) -> Genome:
        """The individual's genome, parsed (once)."""
        if ind.uid not in self._genomes:
            self._genomes[ind.uid] = genome_from_dict(ind.genome, self.spec, f"individual {ind.uid}")
        return self._genomes[ind.uid]

    def _key(self, ind: Individual) -> str:
        if ind.uid not in self._keys:
            g = self._genomes.get(ind.uid) or genome_from_dict(ind.genome, self._loose_spec, f"individual {ind.uid}")
            self._keys[ind.uid] = canonical_key(g)
        return self._keys[ind.uid]

    def _admit(self, genomes: list[tuple[Genome, str | None]]) -> tuple[list[Individual], list[Individual]]:
        """New individuals for the genomes that are new machines, and for each clone (the same
        canonical form as a member of the population or an earlier genome of this batch) the
        individual whose extra sample it is. A genome comes as the operators made it (with its
        canonical form when known): genome_from_dict(genome_to_dict(g)) == g (expr.to_text is exact),
        so it is what parsing its dict gives, without the parse."""
        known = {self._key(i): i for i in self.population}
        new: list[Individual] = []
        clones: list[Individual] = []
        for g, key in genomes:
            key = key if key is not None else canonical_key(g)
            if key in known:
                clones.append(known[key])
                continue
            ind = self._new(genome_to_dict(g))
            self._genomes[ind.uid], self._keys[ind.uid] = g, key
            known[key] = ind
            new.append(ind)
        return new, clones

    @property
    def min_evals(self) -> int:
        """min_evals_hall_of_fame, or its default."""
        given = self.cfg.min_evals_hall_of_fame
        return given if given is not None else default_min_evals(self.cfg.num_re_eval)

    # --- one generation: ask, evaluate (the caller's), tell
    def ask(self) -> list[EvalRequest]:
        """This generation's evaluation requests: the newborn (generation 0: the first population), clones
        of members (one more sample each) and the re-evaluated members; each with its own seed."""
        if self._asked is not None:
            raise RuntimeError("Evolution.ask() called twice: tell() the results of the last ask() first")
        t0 = time.perf_counter()
        cfg = self.cfg
        if self.generation == 0:
            if self.evolver is not None:
                genomes = [self._call_plugin("start_genome") for _ in range(cfg.num_population)]
            else:
                n = creation_count(cfg, self.tmpl)
                genomes = [operators.create(self.spec, self.rng, n) for _ in range(cfg.num_population)]
            offspring, clones = self._admit([(g, None) for g in genomes])
            re_eval: list[Individual] = []
        else:
            offspring, clones = self._admit(self._offspring())
            if self.objectives is None:
                re_eval = choose_re_eval(self.population, cfg.num_re_eval, self._variance)
            else:  # fewest evaluations first; stable: NSGA-II order
                re_eval = sorted(self.population, key=lambda i: i.num_evals)[:cfg.num_re_eval]
        bots = cfg.num_bots if cfg.eval_mode == "swarm" else 1
        pending: dict[int, int] = {}
        requests = []
        for ind in offspring + clones + re_eval:  # each evaluation of an individual has its own index
            index = ind.num_evals + pending.get(ind.uid, 0)
            pending[ind.uid] = pending.get(ind.uid, 0) + 1
            requests.append(EvalRequest(ind.uid, ind.genome, derive_seed(self.seed, ind.uid, index), index, bots))
        self._asked = _Asked(t0, offspring, clones, re_eval, requests)
        return list(requests)

    def tell(self, results: list[EvalResult], counters: dict[str, int] | None = None) -> GenerationRecord:
        """The results of the last ask()'s requests (one each, in request order): samples, survivors, hall
        of fame and the generation's stats row, which is returned. `counters`: the evaluator's retries,
        restarts and timeouts during this generation (for the row)."""
        asked, self._asked = self._asked, None
        if asked is None:
            raise RuntimeError("Evolution.tell() called without ask(): ask() for the generation's requests first")
        requests = asked.requests
        if len(results) != len(requests) or any((r.uid, r.index) != (q.uid, q.index)
                                                for r, q in zip(results, requests)):
            raise RuntimeError("evaluator returned results that do not match the requests in order")
        failures = self._record(results, asked.offspring + asked.clones + asked.re_eval)
        newborn = {i.uid for i in asked.offspring}
        candidates = self.population + asked.offspring
        survivors = self.survival.select(candidates, asked.offspring, self.cfg.num_population)
        for ind in survivors:
            if ind.uid not in newborn:
                ind.age += 1
        # the hall of fame sees every candidate (re-evaluated losers too), with the survivors' new ages
        if self.objectives is not None:
            self._update_front(candidates)
        else:
            self._update_hall_of_fame(candidates)
        self._keep(survivors)
        counted = {k: (counters or {}).get(k, 0) for k in COUNTERS}
        row = self._row(len(requests), len(asked.re_eval), len(asked.clones), failures, counted,
                        time.perf_counter() - asked.t0)
        self.rows.append(row)
        self.generation += 1
        return row

    def step(self, evaluator: Evaluator) -> GenerationRecord:
        """One generation on `evaluator`: ask, evaluate, tell (for tests and plain loops)."""
        before = {k: evaluator.counters.get(k, 0) for k in COUNTERS}
        requests = self.ask()
        results = evaluator.evaluate(requests) if requests else []
        return self.tell(results, {k: evaluator.counters.get(k, 0) - before[k] for k in COUNTERS})

    def _record(self, results: list[EvalResult], asked: list[Individual]) -> dict[str, int]:
        """Each result as a sample of its individual (or a failure); the failures by status."""
        by_uid = {i.uid: i for i in asked}
        failures: dict[str, int] = {}
        for r in results:
            ind = by_uid[r.uid]
            vector = [r.objectives.get(n, math.nan) for n in self.objectives.names] if self.objectives else []
            if r.status == DONE and math.isfinite(r.fitness) and is_finite(vector):
                ind.samples.append(float(r.fitness))
                if self.objectives:
                    ind.objective_samples.append([float(v) for v in vector])
                if r.end_xy_m:
                    ind.end_samples.append([float(v) for v in r.end_xy_m])
            else:
                ind.failures += 1
                status = r.status if r.status in (TIMEOUT, CRASH) else FAIL  # a DONE with NaN fitness: FAIL
                failures[status] = failures.get(status, 0) + 1
        return failures

    def _keep(self, survivors: list[Individual]) -> None:
        """The survivors become the population; the caches keep only what is still alive."""
        self.population = survivors
        alive = {i.uid for i in survivors}
        self._keys = {uid: k for uid, k in self._keys.items() if uid in alive}
        self._genomes = {uid: g for uid, g in self._genomes.items() if uid in alive}
        current = {(i.uid, len(i.samples)) for i in survivors + self.hall_of_fame}
        self._spread = {k: v for k, v in self._spread.items() if k[1:] in current}

    def _update_hall_of_fame(self, seen: list[Individual]) -> None:
        entries = {i.uid: i for i in self.hall_of_fame}
        entries.update({i.uid: i for i in seen if not math.isnan(i.fitness)})
        n = self.min_evals
        best = sorted(entries.values(), key=lambda i: evidence_key(i, n))[:self.cfg.size_hall_of_fame]
        kept = {id(i) for i in self.hall_of_fame}  # entries already copied; a candidate is copied once it is in
        self.hall_of_fame = [i if id(i) in kept else i.copy() for i in best]

    # --- multi-objective runs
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

    def _row(self, evaluations: int, re_evaluations: int, clones_merged: int, failures: dict[str, int],
             counters: dict[str, int], wall_s: float) -> StatsRow:
        values = [i.fitness for i in self.population if not math.isnan(i.fitness)]
        nan = math.nan
        n = self.min_evals
        best, extra = min(self.population, key=lambda i: evidence_key(i, n)), {}
        top = self.hall_of_fame[0] if self.hall_of_fame else None
        if self.objectives is not None:
            valid = [i for i in self.population if i.objective_samples]
            best = min(valid, key=self._front_key) if valid else best
            extra = objective_columns([i.objective_means for i in valid], self.objectives)
        return StatsRow(
            generation=self.generation, evaluations=evaluations, re_evaluations=re_evaluations,
            failures=sum(failures.values()), failures_fail=failures.get(FAIL, 0),
            failures_timeout=failures.get(TIMEOUT, 0), failures_crash=failures.get(CRASH, 0),
            retries=counters["retries"], restarts=counters["restarts"], timeouts=counters["timeouts"],
            clones_merged=clones_merged, distinct_genomes=len({self._key(i) for i in self.population}),
            fitness_min=min(values) if values else nan, fitness_max=max(values) if values else nan,
            fitness_mean=statistics.fmean(values) if values else nan,
            fitness_std=statistics.pstdev(values) if values else nan,
            fitness_median=statistics.median(values) if values else nan,
            best_uid=best.uid, best_age=best.age, best_num_evals=best.num_evals,
            hall_of_fame_uid=top.uid if top else -1, hall_of_fame_fitness=top.fitness if top else nan,
            hall_of_fame_num_evals=top.num_evals if top else 0,
            wall_s=wall_s, evals_per_s=evaluations / wall_s if wall_s > 0 else 0.0, extra=extra)

    def hall_of_fame_json(self, shared: bool = False) -> dict[str, Any]:
        """Single objective: the best size_hall_of_fame. Multi-objective: the Pareto front, with the run's
        objectives (name: direction) and, per entry, its objective means and samples. `shared`: the
        genomes are the hall of fame's own dicts, not copies (for encoding at once)."""
        obj = self.objectives
        head: dict[str, Any] = {"format": HALL_OF_FAME_FORMAT, "version": HALL_OF_FAME_VERSION}
        if obj is not None:
            head["objectives"] = dict(zip(obj.names, obj.directions))
            head["hv_reference"] = list(obj.reference)
        entries = []
        for i in self.hall_of_fame:
            e = {"uid": i.uid, "birth": i.birth, "age": i.age, "fitness": i.fitness,
                 "std": self._std(i), "num_evals": i.num_evals,
                 "samples": list(i.samples), "failures": i.failures}
            if obj is not None:
                e["objectives"] = dict(zip(obj.names, i.objective_means))
                e["objective_samples"] = [list(v) for v in i.objective_samples]
            entries.append({**e, "genome": i.genome if shared else _copy(i.genome)})
        return {**head, "individuals": entries}


def _copy(genome: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of a genome dict (plain JSON data), so plug-ins cannot change the population's."""
    return copy.deepcopy(genome)
