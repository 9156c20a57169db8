"""A run and its directory: dse evolve's sequence, the generation files, post-evaluation, test-eval."""
