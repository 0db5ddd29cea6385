"""Coarse-to-fine survey planning: coverage, ROIs, routing, energy, fleets, the planner operator.

``OPERATOR`` is loaded lazily so that importing the pure algorithms does not
pull in the operator (and so ``run: operators.planner`` works in a dataflow).
"""


def __getattr__(name):
    if name == "OPERATOR":
        from .planner_op import OPERATOR

        return OPERATOR
    raise AttributeError(name)
