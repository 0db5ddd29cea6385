"""The habitat model's features: their names and how a column set becomes a matrix.

Kept apart from :mod:`.model` so that what only names features (the
operator's parameters, the bench) does not load scikit-learn.

A feature is any named water variable: a ``WaterSample`` field (``ph``,
``temp_c``, ...) or a name of its ``extra`` dict (``salinity_psu``,
``chlorophyll_ugl``, ...). A squared term is named ``<name>^2``.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

#: Water parameters the model uses by default (``WaterSample`` field names).
DEFAULT_FEATURES = ("ph", "temp_c", "do_mgl", "turbidity_ntu")

#: The ``WaterSample`` fields that hold water values.
SAMPLE_FIELDS = ("ph", "temp_c", "do_mgl", "turbidity_ntu", "tds_ppm", "ec_us_cm")

SQUARED = "^2"


def features_matrix(samples: dict[str, np.ndarray], names: Sequence[str]) -> np.ndarray:
    """Stack named columns into (n, f); an unknown name is a clear error.

    A name ``<x>^2`` is the square of column ``x``.
    """
    base = [n[: -len(SQUARED)] if n.endswith(SQUARED) else n for n in names]
    missing = sorted({b for b in base if b not in samples})
    if missing:
        raise KeyError(f"unknown feature(s) {missing}; have {sorted(samples)}")
    cols = []
    for n, b in zip(names, base):
        x = np.asarray(samples[b], dtype=float)
        cols.append(x * x if n.endswith(SQUARED) else x)
    return np.column_stack(cols) if cols else np.zeros((0, 0))


def expand_names(names: Sequence[str], quadratic: Iterable[str] = ()) -> list[str]:
    """The model's terms: ``names`` then ``<q>^2`` for each quadratic name, in ``names`` order."""
    quad = set(quadratic)
    unknown = sorted(quad - set(names))
    if unknown:
        raise ValueError(f"quadratic terms {unknown} are not among the features {list(names)}")
    return list(names) + [n + SQUARED for n in names if n in quad]


def sample_columns(samples) -> dict[str, np.ndarray]:
    """Columns of a sequence of ``WaterSample``: ``t``, the fields and every ``extra`` name.

    A value a sample does not have is NaN.
    """
    samples = list(samples)
    n = len(samples)
    cols: dict[str, np.ndarray] = {"t": np.fromiter((s.t for s in samples), float, n)}
    for f in SAMPLE_FIELDS:
        cols[f] = np.array([np.nan if getattr(s, f) is None else getattr(s, f) for s in samples],
                           dtype=float).reshape(n)
    extra_names = sorted({k for s in samples for k in s.extra})
    for k in extra_names:
        cols[k] = np.array([s.extra.get(k, np.nan) for s in samples], dtype=float).reshape(n)
    return cols
