"""Where evaluations run: the coordinator and its backends (local world processes, Ray actors)."""
