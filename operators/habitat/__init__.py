"""Habitat model: label alignment, fish detection, logistic model, validation, maps.

``run: operators.habitat`` in a dataflow finds the operator here; it is
imported on first use so that the pure modules load without it.
"""


def __getattr__(name):
    if name == "OPERATOR":
        from .habitat_op import OPERATOR

        return OPERATOR
    raise AttributeError(name)
