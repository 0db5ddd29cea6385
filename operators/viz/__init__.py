"""Rerun visualisation (scene conversions + the viz operator) and the mission report.

``run: operators.viz`` in a dataflow finds the operator here; it is imported
on first use so that the pure modules (and the report) load without rerun.
"""


def __getattr__(name):
    if name == "OPERATOR":
        from .viz_op import OPERATOR

        return OPERATOR
    raise AttributeError(name)
