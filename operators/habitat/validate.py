"""Honest validation of the habitat model.

Samples along a track are spatially autocorrelated: a random K-fold puts
neighbours of every test sample in the training set and reports an optimistic
score. :func:`compare_cv` runs a *grouped* K-fold (groups = ROI, or square
spatial blocks of ``block_m`` from :func:`spatial_blocks`) beside the random
(stratified) K-fold, so the optimism is visible. :func:`evaluate_heldout`
scores a model on sites it never saw (the paper's "train on the stage-1
survey, predict in the ROIs").

Metrics (scikit-learn): confusion matrix ``[[tn, fp], [fn, tp]]``, precision,
recall, accuracy, ROC AUC, TSS (sensitivity + specificity - 1), Brier score,
on out-of-fold probabilities pooled over the folds. A metric that is
undefined (AUC with one class present, precision with no positive call) is
NaN. A fold whose training part holds one class only cannot be fitted; its
test rows are left out of the pooled scores and counted in ``n_unscored``.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import clone
from sklearn.metrics import (accuracy_score, brier_score_loss, confusion_matrix,
                             precision_score, recall_score, roc_auc_score)
from sklearn.model_selection import GroupKFold, KFold, StratifiedKFold

from .model import HabitatClassifier


def spatial_blocks(east_m, north_m, block_m: float) -> np.ndarray:
    """Group id of each point: the ``block_m`` square it falls in (grid from 0, 0).

    Returns an int64 array; NaN positions get -1.
    """
    if not block_m > 0:
        raise ValueError(f"block_m must be > 0, got {block_m}")
    e = np.asarray(east_m, float)
    n = np.asarray(north_m, float)
    ok = np.isfinite(e) & np.isfinite(n)
    ix = np.zeros(e.shape, np.int64)
    iy = np.zeros(e.shape, np.int64)
    ix[ok] = np.floor(e[ok] / block_m).astype(np.int64)
    iy[ok] = np.floor(n[ok] / block_m).astype(np.int64)
    # Shift both indices to start at 0, then number the blocks row by row.
    ix -= ix[ok].min() if ok.any() else 0
    iy -= iy[ok].min() if ok.any() else 0
    g = ix * (int(iy.max()) + 1 if ok.any() else 1) + iy
    g[~ok] = -1
    return g


def classification_metrics(y_true, p_fish, threshold: float = 0.5) -> tuple[dict, list]:
    """Scores of probabilities against 0/1 labels.

    Returns
    -------
    values : dict[str, float]
        n, n_positive, precision, recall, accuracy, auc, tss, brier
    confusion : list[list[int]]
        ``[[tn, fp], [fn, tp]]``
    """
    y = np.asarray(y_true).astype(int)
    p = np.asarray(p_fish, float)
    ok = np.isfinite(p)
    y, p = y[ok], p[ok]
    nan = float("nan")
    values = {"n": float(y.size), "n_positive": float(y.sum())}
    if y.size == 0:
        values.update(precision=nan, recall=nan, accuracy=nan, auc=nan, tss=nan, brier=nan)
        return values, [[0, 0], [0, 0]]
    yhat = (p > threshold).astype(int)
    cm = confusion_matrix(y, yhat, labels=[0, 1])
    tn, fp, fn, tp = (int(v) for v in cm.ravel())
    both = 0 < y.sum() < y.size
    sens = tp / (tp + fn) if tp + fn else nan
    spec = tn / (tn + fp) if tn + fp else nan
    values.update(
        precision=float(precision_score(y, yhat, zero_division=np.nan)),
        recall=float(recall_score(y, yhat, zero_division=np.nan)),
        accuracy=float(accuracy_score(y, yhat)),
        auc=float(roc_auc_score(y, p)) if both else nan,
        tss=float(sens + spec - 1.0),
        brier=float(brier_score_loss(y, p, labels=[0, 1])),
    )
    return values, cm.tolist()


def out_of_fold(estimator, X, y, splits) -> np.ndarray:
    """Out-of-fold fish probabilities (NaN for folds that could not be fitted)."""
    p = np.full(len(y), np.nan)
    for train, test in splits:
        if np.unique(y[train]).size < 2:
            continue
        m = clone(estimator).fit(X[train], y[train])
        p[test] = m.p_fish(X[test])
    return p


def cross_validate(X, y, *, groups=None, n_splits: int = 5, seed: int = 0,
                   estimator=None) -> tuple[dict, list]:
    """K-fold cross-validation: grouped when ``groups`` is given, else stratified random.

    The number of folds is reduced to the number of groups (or of the rarer
    class's samples) when there are fewer; with fewer than 2 the metrics are
    NaN and ``n_splits`` is 0.

    Returns ``(values, confusion)`` as :func:`classification_metrics`, plus
    ``n_splits`` and ``n_unscored`` in ``values``.
    """
    est = estimator if estimator is not None else HabitatClassifier()
    X = np.asarray(X, float)
    y = np.asarray(y).astype(int)
    keep = ~np.isnan(X).any(axis=1)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.dtype.kind in "iu":
            keep &= groups != -1  # -1: no position, so no block
        groups = groups[keep]
    X, y = X[keep], y[keep]
    if groups is not None:
        k = min(n_splits, np.unique(groups).size)
        splits = list(GroupKFold(n_splits=k).split(X, y, groups)) if k >= 2 else []
    else:
        rare = int(min(y.sum(), y.size - y.sum()))
        k = min(n_splits, y.size)
        if rare >= k >= 2:
            splits = list(StratifiedKFold(k, shuffle=True, random_state=seed).split(X, y))
        elif k >= 2:
            splits = list(KFold(k, shuffle=True, random_state=seed).split(X))
        else:
            splits = []
    p = out_of_fold(est, X, y, splits) if splits else np.full(len(y), np.nan)
    values, cm = classification_metrics(y, p)
    values["n_splits"] = float(len(splits))
    values["n_unscored"] = float(np.isnan(p).sum())
    return values, cm


def compare_cv(X, y, groups, *, n_splits: int = 5, seed: int = 0, estimator=None
               ) -> dict[str, tuple[dict, list]]:
    """Grouped and random CV side by side: ``{"cv_grouped": ..., "cv_random": ...}``."""
    return {
        "cv_grouped": cross_validate(X, y, groups=groups, n_splits=n_splits, seed=seed,
                                     estimator=estimator),
        "cv_random": cross_validate(X, y, n_splits=n_splits, seed=seed, estimator=estimator),
    }


def evaluate_heldout(model: HabitatClassifier, X, y, groups=None,
                     threshold: float = 0.5) -> tuple[dict, list]:
    """Score a fitted model on held-out sites; per-group AUC as ``auc_<group>``."""
    X = np.asarray(X, float)
    y = np.asarray(y).astype(int)
    p = model.p_fish(X)
    values, cm = classification_metrics(y, p, threshold)
    if groups is not None:
        groups = np.asarray(groups)
        for g in np.unique(groups):
            sel = groups == g
            v, _ = classification_metrics(y[sel], p[sel], threshold)
            values[f"auc_{g}"] = v["auc"]
            values[f"n_{g}"] = v["n"]
    return values, cm


def train_one_predict_rest(X, y, groups, *, estimator=None,
                           train_group=None) -> dict[str, tuple[dict, list]]:
    """Fit on one group (e.g. one training ROI), score on each of the others.

    ``train_group`` defaults to the group with the most positives. Returns
    ``{str(group): (values, confusion)}`` for every other group plus
    ``"all_heldout"`` pooled.
    """
    est = estimator if estimator is not None else HabitatClassifier()
    X = np.asarray(X, float)
    y = np.asarray(y).astype(int)
    groups = np.asarray(groups)
    ok = ~np.isnan(X).any(axis=1)
    X, y, groups = X[ok], y[ok], groups[ok]
    if train_group is None:
        uniq = np.unique(groups)
        train_group = uniq[int(np.argmax([y[groups == g].sum() for g in uniq]))]
    tr = groups == train_group
    model = clone(est).fit(X[tr], y[tr])
    out = {}
    for g in np.unique(groups[~tr]):
        sel = groups == g
        out[str(g)] = classification_metrics(y[sel], model.p_fish(X[sel]))
    out["all_heldout"] = classification_metrics(y[~tr], model.p_fish(X[~tr]))
    return out

