"""Closed-loop evaluation (docs/evaluation.md): trials, stall criterion, success judge, automated
reviewer, Table I, the wiping figure, the mechanism audit and `tract eval` / `tract audit`."""
