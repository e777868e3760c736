"""Tools for testing an ECS with enginesim: the fuzzable scenario space (`FaultSpace`),
hypothesis strategies over it (`strategies`, needs hypothesis) and engine invariants
(`invariants`) to assert on any results."""
from .space import Choice, FaultSpace, Grid, Signed

__all__ = ["Choice", "FaultSpace", "Grid", "Signed"]
