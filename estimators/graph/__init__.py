"""The factor-graph core shared by the smoothers: arrowhead normal equations, their compiled solver and
marginals, and Gauss-Newton / Levenberg-Marquardt over them (:mod:`.blocks`, :mod:`.normal_equations`,
:mod:`.optimize`)."""

from estimators.graph.normal_equations import Marginals, NormalEquations
from estimators.graph.optimize import GraphProblem, OptimizeInfo, optimize

__all__ = ["NormalEquations", "Marginals", "optimize", "OptimizeInfo", "GraphProblem"]
