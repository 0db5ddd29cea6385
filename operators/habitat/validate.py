"""Honest validation of the habitat model.

Samples along a track are spatially autocorrelated: a random K-fold puts
neighbours of every test sample in the training set and reports an optimistic
score. :func:`compare_cv` runs a *grouped* K-fold (groups = ROI, or square
spatial blocks of ``block_m`` from :func:`spatial_blocks`) beside the random
(stratified) K-fold, so the optimism is visible. The grouped K-fold is
stratified (``StratifiedGroupKFold``) and has at most as many folds as
groups holding fish, so that every training part holds fish and every test
row is scored; :func:`block_size_m` derives the block from the survey's
extent and the features' spatial autocorrelation instead of a fixed 50 m. :func:`evaluate_heldout`
scores a model on sites it never saw (the paper's "train on the stage-1
survey, predict in the ROIs").

Metrics (scikit-learn): confusion matrix ``[[tn, fp], [fn, tp]]``, precision,
recall, accuracy, ROC AUC, TSS (sensitivity + specificity - 1), Brier score,
mean p against prevalence and the calibration slope and intercept (logistic
regression of the labels on the logit of p: slope 1 and intercept 0 when
calibrated), on out-of-fold probabilities pooled over the folds;
:func:`reliability` bins them for a reliability diagram. A metric that is
undefined (AUC with one class present, precision with no positive call) is
NaN. A fold whose training part holds one class only cannot be fitted; its
test rows are left out of the pooled scores and counted in ``n_unscored``.
"""

from __future__ import annotations

import numpy as np
from sklearn.base import clone
from sklearn.metrics import (accuracy_score, brier_score_loss, confusion_matrix,
                             precision_score, recall_score, roc_auc_score)
from sklearn.model_selection import KFold, StratifiedGroupKFold, StratifiedKFold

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
        values.update(precision=nan, recall=nan, accuracy=nan, auc=nan, tss=nan, brier=nan,
                      mean_p=nan, prevalence=nan, calibration_slope=nan,
                      calibration_intercept=nan)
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
        mean_p=float(p.mean()),
        prevalence=float(y.mean()),
    )
    values["calibration_slope"], values["calibration_intercept"] = calibration_line(y, p)
    return values, cm.tolist()


def calibration_line(y_true, p_fish) -> tuple[float, float]:
    """Slope and intercept of ``logit P(y=1) = a + b logit(p)`` (Cox 1958), unpenalised.

    NaN when the labels hold one class only or p does not vary.
    """
    from sklearn.linear_model import LogisticRegression

    y = np.asarray(y_true).astype(int)
    p = np.clip(np.asarray(p_fish, float), 1e-9, 1 - 1e-9)
    ok = np.isfinite(p)
    y, p = y[ok], p[ok]
    if not (0 < y.sum() < y.size) or np.ptp(p) == 0:
        return float("nan"), float("nan")
    z = np.log(p / (1 - p))[:, None]
    lr = LogisticRegression(C=np.inf, max_iter=1000).fit(z, y)
    return float(lr.coef_[0, 0]), float(lr.intercept_[0])


def reliability(y_true, p_fish, n_bins: int = 10) -> dict[str, list[float]]:
    """A reliability diagram's points: per bin of p (equal counts), mean p and fish rate.

    Returns ``{"mean_p": [...], "observed": [...], "n": [...]}`` (bins with rows only).
    """
    y = np.asarray(y_true).astype(float)
    p = np.asarray(p_fish, float)
    ok = np.isfinite(p)
    y, p = y[ok], p[ok]
    out: dict[str, list[float]] = {"mean_p": [], "observed": [], "n": []}
    if p.size == 0:
        return out
    order = np.argsort(p, kind="stable")
    for idx in np.array_split(order, min(n_bins, p.size)):
        if idx.size:
            out["mean_p"].append(float(p[idx].mean()))
            out["observed"].append(float(y[idx].mean()))
            out["n"].append(float(idx.size))
    return out


def block_size_m(east_m, north_m, X=None, *, n_splits: int = 5, max_pairs: int = 200_000,
                 seed: int = 0) -> tuple[float, str]:
    """A spatial block size for grouped CV, m, and how it was chosen.

    The block should be at least the distance over which the features stay
    correlated (neighbours within it tell the model what a held-out sample
    looks like), and small enough to leave ``n_splits`` or more blocks in
    each direction of the survey. The correlation range is the first lag at
    which the features' mean correlogram (pairs of standardised values, in
    distance bins) falls below 1/e; the block is that range, clipped to
    ``[extent / 20, extent / (2 n_splits)]``, where extent is the diagonal
    of the survey's bounding box. Without features, or when no range is
    found, it is ``extent / (2 n_splits)``.
    """
    e = np.asarray(east_m, float)
    n = np.asarray(north_m, float)
    ok = np.isfinite(e) & np.isfinite(n)
    e, n = e[ok], n[ok]
    if e.size < 2:
        raise ValueError("need at least 2 positions to size spatial blocks")
    extent = float(np.hypot(np.ptp(e), np.ptp(n)))
    if not extent > 0:
        raise ValueError("all positions are the same point: no spatial blocks")
    lo, hi = extent / 20.0, extent / (2.0 * n_splits)
    if X is None:
        return hi, f"extent {extent:.0f} m / {2 * n_splits}"
    Z = np.asarray(X, float)[ok]
    good = np.isfinite(Z).all(axis=1)
    e, n, Z = e[good], n[good], Z[good]
    sd = Z.std(axis=0)
    Z = (Z[:, sd > 0] - Z[:, sd > 0].mean(axis=0)) / sd[sd > 0]
    if Z.shape[1] == 0 or e.size < 10:
        return hi, f"extent {extent:.0f} m / {2 * n_splits} (features do not vary)"
    rng = np.random.default_rng(seed)
    m = min(max_pairs, e.size * (e.size - 1) // 2)
    # Pairs drawn at random: positions are sorted first, so the draw does not
    # depend on the order the samples came in.
    order = np.lexsort((n, e))
    e, n, Z = e[order], n[order], Z[order]
    i = rng.integers(0, e.size, m)
    j = rng.integers(0, e.size, m)
    keep = i != j
    i, j = i[keep], j[keep]
    d = np.hypot(e[i] - e[j], n[i] - n[j])
    r = (Z[i] * Z[j]).mean(axis=1)
    edges = np.linspace(0.0, extent / 2.0, 41)
    b = np.digitize(d, edges) - 1
    for k in range(edges.size - 1):
        sel = b == k
        if sel.sum() >= 30 and r[sel].mean() < np.exp(-1.0):
            rng_m = float(edges[k])
            block = float(np.clip(rng_m, lo, hi))
            return block, (f"correlation range {rng_m:.0f} m, clipped to "
                           f"[{lo:.0f}, {hi:.0f}] m (extent {extent:.0f} m)")
    return hi, f"extent {extent:.0f} m / {2 * n_splits} (no correlation range found)"


def density_weights(east_m, north_m, cell_m: float) -> np.ndarray:
    """Inverse sampling-density weights, mean 1: each ``cell_m`` square weighs the same.

    Stage 2 samples the ROIs densely (preferential sampling); unweighted, the
    refined model is fitted to the ROIs' conditions at the expense of the
    rest of the lake. With these weights each occupied cell counts once,
    however many samples it holds.
    """
    k = _cell_counts(east_m, north_m, cell_m)
    return _mean_one(np.divide(1.0, k, out=np.zeros(k.shape), where=k > 0))


def _cell_counts(east_m, north_m, cell_m: float) -> np.ndarray:
    """How many samples share each sample's ``cell_m`` square (0 without a position)."""
    g = spatial_blocks(east_m, north_m, cell_m)
    k = np.zeros(g.shape, float)
    ok = g >= 0
    if ok.any():
        _, inv, counts = np.unique(g[ok], return_inverse=True, return_counts=True)
        k[ok] = counts[inv.reshape(-1)]
    return k


def _mean_one(w: np.ndarray) -> np.ndarray:
    """``w`` scaled to mean 1 over the samples with a weight (all zero stays zero)."""
    ok = w > 0
    return w * (ok.sum() / w.sum()) if ok.any() else w


def capped_density_weights(east_m, north_m, cell_m: float, cap: float) -> np.ndarray:
    """Weights that bring no ``cell_m`` square above ``cap`` samples' worth, mean 1.

    A cell with ``k`` samples weighs ``min(k, cap)``: each of its samples
    ``min(1, cap / k)``. With ``cap`` the survey's own density (samples per
    occupied cell of stage 1), only what stage 2 added beyond it is down-weighted,
    and the lanes of stage 1 count as they were sampled.
    """
    if not cap > 0:
        raise ValueError(f"cap must be > 0, got {cap}")
    k = _cell_counts(east_m, north_m, cell_m)
    return _mean_one(np.divide(np.minimum(k, cap), k, out=np.zeros(k.shape), where=k > 0))


def stage2_capped_weights(east_m, north_m, stage, cell_m: float, cap: float) -> np.ndarray:
    """The survey at full weight, what later stages added down to its density; mean 1.

    Each stage-1 sample weighs 1. The ``k`` samples of later stages (stage 2
    in the ROIs, and any taken after it) in one ``cell_m`` square weigh
    ``min(1, cap / k)`` each, so that together they count at most ``cap``
    samples: with ``cap`` the survey's own density (:func:`stage_density` of
    stage 1), a square stage 2 revisited counts as surveyed once more at the
    lanes' density, however long the boat stayed there. Unlike
    :func:`capped_density_weights`, the survey's samples are never
    down-weighted, and stage 2 still adds to the squares it shares with the
    lanes. A later-stage sample without a position (no square) weighs 0.

    Parameters
    ----------
    east_m, north_m : arrays (n,), sample positions, m (NaN: none).
    stage : array (n,), each sample's mission stage (1: the survey).
    cell_m : float, the square's side, m.
    cap : float, > 0: the most a square's later-stage samples weigh together.

    Returns
    -------
    w : array (n,), >= 0, mean 1 over the samples with a weight.
    """
    if not cap > 0:
        raise ValueError(f"cap must be > 0, got {cap}")
    st = np.asarray(stage)
    e = np.asarray(east_m, float)
    if st.shape != e.shape:
        raise ValueError(f"stage has shape {st.shape}, positions {e.shape}")
    later = st != 1
    w = np.ones(e.shape, float)
    if later.any():
        k = _cell_counts(e[later], np.asarray(north_m, float)[later], cell_m)
        w[later] = np.divide(np.minimum(k, cap), k, out=np.zeros(k.shape), where=k > 0)
    return _mean_one(w)


def decluster_weights(east_m, north_m, t_s, cell_m: float, cap: int) -> np.ndarray:
    """Spatial thinning as 0/1 weights: the first ``cap`` samples in time of each cell.

    The declustered sample keeps every cell's first visits (the survey's
    density) and leaves out the repeats stage 2 piled on top of them.
    """
    if cap < 1:
        raise ValueError(f"cap must be >= 1, got {cap}")
    g = spatial_blocks(east_m, north_m, cell_m)
    w = np.zeros(g.shape, float)
    order = np.lexsort((np.asarray(t_s, float), g))  # by cell, then time
    gs = g[order]
    start = np.r_[0, np.flatnonzero(np.diff(gs)) + 1]
    rank = np.arange(gs.size) - np.repeat(start, np.diff(np.r_[start, gs.size]))
    w[order] = ((rank < cap) & (gs >= 0)).astype(float)
    return w


def stage_density(east_m, north_m, cell_m: float) -> float:
    """Mean samples per occupied ``cell_m`` square (the survey's own density)."""
    g = spatial_blocks(east_m, north_m, cell_m)
    g = g[g >= 0]
    return float(g.size / np.unique(g).size) if g.size else 1.0


def out_of_fold(estimator, X, y, splits) -> np.ndarray:
    """Out-of-fold fish probabilities (NaN for folds that could not be fitted)."""
    p = np.full(len(y), np.nan)
    for train, test in splits:
        if np.unique(y[train]).size < 2:
            continue
        m = clone(estimator).fit(X[train], y[train])
        p[test] = m.p_fish(X[test])
    return p


def cv_predictions(X, y, *, groups=None, n_splits: int = 5, seed: int = 0,
                   estimator=None) -> tuple[np.ndarray, np.ndarray, int]:
    """Out-of-fold probabilities of :func:`cross_validate`'s folds.

    Returns ``(p, keep, n_splits)``: ``p`` for the rows in ``keep`` (rows
    with every feature and, when grouped, a group), NaN where unscored.
    """
    est = estimator if estimator is not None else HabitatClassifier(feature_names="positional")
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
        # Every fold's training part must hold fish: no more folds than groups with fish.
        k = min(n_splits, np.unique(groups[y == 1]).size, np.unique(groups[y == 0]).size)
        splits = list(StratifiedGroupKFold(n_splits=k).split(X, y, groups)) if k >= 2 else []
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
    return p, keep, len(splits)


def cross_validate(X, y, *, groups=None, n_splits: int = 5, seed: int = 0,
                   estimator=None) -> tuple[dict, list]:
    """K-fold cross-validation: grouped when ``groups`` is given, else stratified random.

    The number of folds is reduced to the number of groups holding each class
    (or of the rarer class's samples) when there are fewer; with fewer than
    2 the metrics are NaN and ``n_splits`` is 0. Grouped folds are
    ``StratifiedGroupKFold`` without shuffling: they depend on the groups'
    labels, not on the order of the rows.

    Returns ``(values, confusion)`` as :func:`classification_metrics`, plus
    ``n_splits`` and ``n_unscored`` in ``values``.
    """
    p, keep, k = cv_predictions(X, y, groups=groups, n_splits=n_splits, seed=seed,
                                estimator=estimator)
    values, cm = classification_metrics(np.asarray(y).astype(int)[keep], p)
    values["n_splits"] = float(k)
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
    est = estimator if estimator is not None else HabitatClassifier(feature_names="positional")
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

