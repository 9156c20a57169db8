"""An example evolver plug-in (the original's): every individual starts as config.start_genome and a
child is a copy of its first parent.

Copy this file to ./evolver.py (or point file_evolver / --file-evolver at it) and edit the class:

* ``start_genome(self)`` returns the genome of one new individual of generation 0: a genome dict
  (as in templates/example_genome.json) or a dse_cli.genome.Genome.
* ``reproduce(self, genomes)`` gets the genome dicts of the selected parents (a list) and returns one
  child genome; ``reproduce(self, *genomes)`` works too. Children are repaired into the template's
  limits (max_transitions, max_transitions_same) before they are evaluated.
* For randomness use ``self.rng``: dse sets it to the run's random.Random, seeded by --seed and kept
  in the checkpoint, so a run with your evolver is reproducible and resumes exactly.
"""

from dse_cli.config import config


class Evolver:
    def start_genome(self):
        return config.start_genome

    def reproduce(self, genomes):
        return genomes[0]
