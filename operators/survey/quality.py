"""Plausibility of water values: flag, count, and leave out of fits.

A value outside its variable's plausible range (``Variable.low..high`` in
:mod:`.units`: negative turbidity, pH outside 0-14, DO above 25 mg/L, ...)
is *flagged*: counted by variable and reason, kept in the store as measured
(nothing is lost), and replaced by NaN in what the model is fitted on unless
the caller keeps them. Variables without a known range are not checked.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .units import VARIABLES


def flag_implausible(columns: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Masks of implausible values per variable.

    Returns
    -------
    dict variable -> {"below": bool array, "above": bool array}, only for
    variables with at least one flagged value.
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, values in columns.items():
        var = VARIABLES.get(name)
        if var is None:
            continue
        x = np.asarray(values, float)
        with np.errstate(invalid="ignore"):
            below, above = x < var.low, x > var.high
        if below.any() or above.any():
            out[name] = {"below": below, "above": above}
    return out


def count_flags(flags: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, int]:
    """``{"turbidity_fnu below 0": 12, ...}`` from :func:`flag_implausible`'s masks."""
    counts = {}
    for name, masks in sorted(flags.items()):
        var = VARIABLES[name]
        for reason, bound in (("below", var.low), ("above", var.high)):
            n = int(np.count_nonzero(masks[reason]))
            if n:
                counts[f"{name} {reason} {bound:g}"] = n
    return counts


def without_implausible(columns: Mapping[str, np.ndarray]
                        ) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Copies of ``columns`` with flagged values set to NaN, and the counts."""
    flags = flag_implausible(columns)
    clean = {}
    for name, values in columns.items():
        x = np.array(values, dtype=float)
        if name in flags:
            x[flags[name]["below"] | flags[name]["above"]] = np.nan
        clean[name] = x
    return clean, count_flags(flags)
