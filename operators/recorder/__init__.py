"""Mission store (SQLite, WAL), export to CSV/Parquet, and the recorder operator.

``run: operators.recorder`` in a dataflow finds the operator here; it is
imported on first use so that the pure store loads without it.
"""


def __getattr__(name):
    if name == "OPERATOR":
        from .recorder_op import OPERATOR

        return OPERATOR
    raise AttributeError(name)
