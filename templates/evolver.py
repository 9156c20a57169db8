"""An example evolver plug-in that evolves: mutation and crossover with dse's own operators.

dse uses ./evolver.py whenever it is in the working directory (or the file named by file_evolver /
--evolver-file), and then says so on the header line of `dse evolve`; delete or rename the file to
evolve with the built-in operators (they do the same as this class, with the configured
prob_crossover, prob_mutation, ratio_mutation_atomic and enable_start_mutation). Edit the class:

* ``start_genome(self)`` returns the genome of one new individual of generation 0: a genome dict
  (as in templates/example_genome.json) or a dse_cli.genome.Genome. Here: config.start_genome (the
  genome of file_start_genome, the example genome by default) with three random mutations, so that
  generation 0 is varied.
* ``reproduce(self, genomes)`` gets the genome dicts of the selected parents (a list of two) and
  returns one child genome; ``reproduce(self, *genomes)`` works too. Children are repaired into the
  template's limits (max_transitions, max_transitions_same) before they are evaluated. Here: a
  crossover of the two parents half of the time, then one mutation.
* For randomness use ``self.rng``: dse sets it to the run's random.Random, seeded by --seed and kept
  in the checkpoint, so a run with your evolver is reproducible and resumes exactly.

The original's example is the smallest evolver there is, and it does not evolve (every individual
is the start genome, every child a copy of its first parent):

    class Evolver:
        def start_genome(self):
            return config.start_genome

        def reproduce(self, genomes):
            return genomes[0]
"""

import random

from dse_cli.config import config
from dse_cli.genome import genome_from_dict, genome_to_dict
from dse_cli.genome import operators
from dse_cli.template import load_template


class Evolver:
    rng = random.Random(0)  # dse replaces it with the run's own

    def __init__(self):
        self.spec = load_template(config.file_template or None).spec  # behaviours, variables, limits

    def start_genome(self):
        genome = genome_from_dict(config.start_genome, self.spec, "start genome")
        for _ in range(3):
            genome = operators.mutate(genome, self.spec, self.rng, start_states=config.enable_start_mutation)
        return genome_to_dict(genome)

    def reproduce(self, genomes):
        child = genome_from_dict(genomes[0], self.spec, "parent 1")
        if self.rng.random() < 0.5:
            child, _ = operators.crossover(child, genome_from_dict(genomes[1], self.spec, "parent 2"), self.spec,
                                           self.rng)
        return genome_to_dict(operators.mutate(child, self.spec, self.rng, start_states=config.enable_start_mutation))
