"""The habitat model's features: their names and how a column set becomes a matrix.

Kept apart from :mod:`.model` so that what only names features (the
operator's parameters, the bench) does not load scikit-learn.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: Water parameters the model uses by default (``WaterSample`` field names).
DEFAULT_FEATURES = ("ph", "temp_c", "do_mgl", "turbidity_ntu")


def features_matrix(samples: dict[str, np.ndarray], names: Sequence[str]) -> np.ndarray:
    """Stack named columns into (n, f); an unknown name is a clear error."""
    missing = [n for n in names if n not in samples]
    if missing:
        raise KeyError(f"unknown feature(s) {missing}; have {sorted(samples)}")
    return np.column_stack([np.asarray(samples[n], dtype=float) for n in names])
