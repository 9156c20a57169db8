"""The evolutionary algorithm: ask/tell generations, survivor selection, ranking, Pareto fronts."""
