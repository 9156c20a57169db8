"""The seeds of a run: a fresh run seed, and the seed of each evaluation, derived from (run seed,
individual uid, evaluation index) so that results never depend on which world or slot ran it."""

from __future__ import annotations

import os


def fresh_seed() -> int:
    return int.from_bytes(os.urandom(4), "little")


def derive_seed(run_seed: int, uid: int, index: int) -> int:
    """The seed of evaluation `index` of individual `uid` in a run with `run_seed`."""
    import numpy as np

    return int(np.random.SeedSequence([run_seed, uid, index]).generate_state(1, np.uint64)[0] >> 1)
