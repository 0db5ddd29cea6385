"""The habitat model: standardised water parameters -> L2 logistic regression.

:class:`HabitatClassifier` is a scikit-learn estimator (``fit`` /
``predict_proba`` / ``predict``, ``get_params`` / ``set_params`` / ``clone``).
It fits a :class:`~sklearn.preprocessing.StandardScaler` and a
:class:`~sklearn.linear_model.LogisticRegression` (L2, ``C``,
``class_weight="balanced"`` by default because fish are rare), then keeps only
the numbers: scaler mean/scale, coefficients, intercept. Probabilities are
computed from those numbers by :func:`probability`, by the fitted model and
by one reloaded from a :class:`oboat.messages.HabitatModel` alike, so the two
give bit-identical predictions.

Missing values: rows with a missing (NaN) feature are dropped for training
(``n_dropped_`` says how many); at prediction, such rows get NaN probability
and ``predict`` the negative class.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from scipy.special import expit
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from oboat.messages import HabitatModel

from .features import DEFAULT_FEATURES

def probability(X, mean, scale, coef, intercept: float) -> np.ndarray:
    """Fish probability from the stored numbers.

    ``p = expit(intercept + sum_j coef_j * (x_j - mean_j) / scale_j)``,
    accumulated feature by feature in a fixed order (no BLAS), so that the
    same numbers give the same bits whatever the memory layout.

    Parameters
    ----------
    X : array (n, f)
    mean, scale, coef : arrays (f,)
    intercept : float

    Returns
    -------
    p : array (n,), NaN where a feature is NaN.
    """
    X = np.asarray(X, dtype=np.float64)
    z = np.full(X.shape[0], float(intercept))
    for j in range(X.shape[1]):
        z = z + float(coef[j]) * ((X[:, j] - float(mean[j])) / float(scale[j]))
    return expit(z)


class HabitatClassifier(ClassifierMixin, BaseEstimator):
    """Logistic regression of fish presence on standardised water parameters.

    Parameters
    ----------
    feature_names : sequence of str, optional
        Names of the columns of ``X`` (default: the four water parameters when
        ``X`` has four columns, else ``x0, x1, ...``).
    C : float
        Inverse L2 regularisation strength (scikit-learn's ``C``).
    class_weight : "balanced" | dict | None
        Passed to ``LogisticRegression``.
    max_iter : int
        Solver iterations (lbfgs).

    Attributes (after fit)
    ----------------------
    classes_, feature_names_, mean_, scale_, coef_ (f,), intercept_ (float),
    n_train_, n_positive_, n_dropped_
    """

    def __init__(self, feature_names: Optional[Sequence[str]] = None, C: float = 1.0,
                 class_weight="balanced", max_iter: int = 1000):
        self.feature_names = feature_names
        self.C = C
        self.class_weight = class_weight
        self.max_iter = max_iter

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True  # rows with NaN are dropped (see module doc)
        tags.classifier_tags.multi_class = False
        return tags

    def fit(self, X, y):
        """Fit on ``X`` (n, f) and binary labels ``y`` (n,)."""
        if not (isinstance(self.C, (int, float)) and self.C > 0):
            raise ValueError(f"C must be a number > 0, got {self.C!r}")
        X, y = validate_data(self, X, y, ensure_all_finite="allow-nan", y_numeric=False)
        check_classification_targets(y)
        names = self._names(X.shape[1])
        ok = ~np.isnan(X).any(axis=1)
        self.n_dropped_ = int((~ok).sum())
        X, y = X[ok], y[ok]
        classes = np.unique(y)
        if classes.size > 2:
            raise ValueError("Only binary classification is supported. "
                             f"HabitatClassifier got {classes.size} classes")
        if classes.size < 2:
            raise ValueError(
                f"need samples of 2 classes to fit, got 1 class {classes.tolist()} "
                f"in {y.size} rows (no fish seen, or fish everywhere)")
        scaler = StandardScaler().fit(X)
        lr = LogisticRegression(C=float(self.C), class_weight=self.class_weight,
                                max_iter=self.max_iter)
        lr.fit(scaler.transform(X), y)
        self.classes_ = lr.classes_
        self.feature_names_ = list(names)
        self.mean_ = scaler.mean_.astype(np.float64)
        self.scale_ = scaler.scale_.astype(np.float64)
        self.coef_ = lr.coef_.ravel().astype(np.float64)
        self.intercept_ = float(lr.intercept_[0])
        self.n_iter_ = lr.n_iter_
        self.n_train_ = int(y.size)
        self.n_positive_ = int((y == self.classes_[1]).sum())
        return self

    def _names(self, n_features: int) -> list[str]:
        if self.feature_names is None:
            if n_features == len(DEFAULT_FEATURES):
                return list(DEFAULT_FEATURES)
            return [f"x{i}" for i in range(n_features)]
        names = list(self.feature_names)
        if len(names) != n_features:
            raise ValueError(f"feature_names has {len(names)} names but X has "
                             f"{n_features} columns")
        return names

    def predict_proba(self, X) -> np.ndarray:
        """(n, 2) probabilities of ``classes_`` (NaN rows where a feature is NaN)."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, ensure_all_finite="allow-nan")
        p = probability(X, self.mean_, self.scale_, self.coef_, self.intercept_)
        return np.column_stack([1.0 - p, p])

    def p_fish(self, X) -> np.ndarray:
        """(n,) probability of the positive class (fish)."""
        return self.predict_proba(X)[:, 1]

    def decision_function(self, X) -> np.ndarray:
        """Log-odds of the positive class."""
        p = self.p_fish(X)
        with np.errstate(divide="ignore"):
            return np.log(p) - np.log1p(-p)

    def predict(self, X) -> np.ndarray:
        """Class labels (threshold 0.5); a row with a missing feature gets the
        negative class (no evidence of fish) — ``predict_proba`` shows it as NaN."""
        p = self.p_fish(X)
        return self.classes_[(p > 0.5).astype(int)]

    # ------------------------------------------------------------ model as data
    def to_message(self, *, boat: str, t: float, trained_on: str = "",
                   version: int = 0) -> HabitatModel:
        """The fitted model as a :class:`HabitatModel` message (labels must be 0/1)."""
        check_is_fitted(self)
        if not (self.classes_.dtype.kind in "iub" and [int(c) for c in self.classes_] == [0, 1]):
            raise ValueError(f"HabitatModel stores 0/1 labels; classes are {self.classes_}")
        return HabitatModel(
            boat=boat, t=t, feature_names=list(self.feature_names_),
            mean=[float(v) for v in self.mean_], scale=[float(v) for v in self.scale_],
            coef=[float(v) for v in self.coef_], intercept=float(self.intercept_),
            n_train=self.n_train_, n_positive=self.n_positive_, c=float(self.C),
            trained_on=trained_on, version=version)

    @classmethod
    def from_message(cls, msg: HabitatModel) -> "HabitatClassifier":
        """A fitted classifier from a :class:`HabitatModel` (checks its consistency)."""
        f = len(msg.feature_names)
        if not (len(msg.mean) == len(msg.scale) == len(msg.coef) == f) or f == 0:
            raise ValueError(
                f"HabitatModel arrays disagree: {f} names, {len(msg.mean)} means, "
                f"{len(msg.scale)} scales, {len(msg.coef)} coefficients")
        scale = np.asarray(msg.scale, dtype=np.float64)
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"HabitatModel scales must be finite and > 0: {msg.scale}")
        if not (np.all(np.isfinite(msg.mean)) and np.all(np.isfinite(msg.coef))
                and np.isfinite(msg.intercept)):
            raise ValueError("HabitatModel has non-finite numbers")
        m = cls(feature_names=list(msg.feature_names), C=msg.c)
        m.classes_ = np.array([0, 1])
        m.feature_names_ = list(msg.feature_names)
        m.mean_ = np.asarray(msg.mean, dtype=np.float64)
        m.scale_ = scale
        m.coef_ = np.asarray(msg.coef, dtype=np.float64)
        m.intercept_ = float(msg.intercept)
        m.n_train_ = msg.n_train
        m.n_positive_ = msg.n_positive
        m.n_dropped_ = 0
        m.n_features_in_ = f
        return m
