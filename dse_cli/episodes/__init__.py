"""An evaluation in a world: the compiled control cycle, spawn poses, swarms, episodes."""
