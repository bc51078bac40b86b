"""Measurement models as GTSAM factors, one factor a module.

Every factor is a :class:`~calibgraph.factors.registry.Factor`: it has a registered ``name``,
declares its ``variables``, states its measurement model in its docstring, and builds the
``gtsam`` factor the solver adds to the graph. ``calibgraph factors`` lists them all, including
those that other packages add through the ``calibgraph.factors`` entry-point group.
"""

from calibgraph.factors.registry import Binding, Factor, Variable, available_factors, get_factor

__all__ = ["Binding", "Factor", "Variable", "available_factors", "get_factor"]
