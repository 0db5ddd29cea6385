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

Calibration: balanced weights fit the model as if half the samples had fish,
so its raw probabilities mean nothing at 2 % prevalence. With
``calibration="prior"`` (the default) the intercept is moved by the prior
correction of King & Zeng (2001), ``logit(prevalence) -
logit(weighted prevalence)``, so that ``p_fish`` is a probability at the
observed prevalence again and a threshold of 0.1 means "1 in 10".

Features are named, always: ``feature_names``, or the columns of a
DataFrame, or ``"positional"`` for ``x0, x1, ...`` when the caller says so.
Unnamed columns are an error (they used to be named after the four water
parameters, whatever they were). ``quadratic`` adds ``<name>^2`` terms for
hump-shaped responses (a fish's preferred temperature).

Order: rows are put in a canonical order before fitting, so the same samples
give the same bits whatever order they arrived in.

Missing values: rows with a missing (NaN) feature are dropped for training
(``n_dropped_`` says how many); at prediction, such rows get NaN probability
and ``predict`` the negative class.
"""

from __future__ import annotations


import numpy as np
from scipy.special import expit
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from oboat.messages import HabitatModel

from .features import SQUARED, expand_names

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
    feature_names : sequence of str | "positional"
        Names of the columns of ``X``; ``None`` takes a DataFrame's column
        names and refuses unnamed columns; ``"positional"`` names them
        ``x0, x1, ...``.
    C : float
        Inverse L2 regularisation strength (scikit-learn's ``C``).
    class_weight : "balanced" | dict | None
        Passed to ``LogisticRegression``.
    max_iter : int
        Solver iterations (lbfgs).
    calibration : "prior" | "none"
        ``"prior"``: correct the intercept back to the observed prevalence
        (see the module doc); ``"none"``: keep the weighted fit's.
    quadratic : sequence of str
        Feature names that also get a squared term.

    Attributes (after fit)
    ----------------------
    classes_, feature_names_ (the inputs), terms_ (inputs then squares),
    mean_, scale_, coef_ (per term), intercept_ (float), prior_shift_
    (added to the intercept by the calibration), n_train_, n_positive_,
    n_dropped_
    """

    def __init__(self, feature_names=None, C: float = 1.0, class_weight="balanced",
                 max_iter: int = 1000, calibration: str = "prior", quadratic=()):
        self.feature_names = feature_names
        self.C = C
        self.class_weight = class_weight
        self.max_iter = max_iter
        self.calibration = calibration
        self.quadratic = quadratic

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.input_tags.allow_nan = True  # rows with NaN are dropped (see module doc)
        tags.classifier_tags.multi_class = False
        return tags

    def fit(self, X, y, sample_weight=None):
        """Fit on ``X`` (n, f) and binary labels ``y`` (n,).

        ``sample_weight`` (n,), optional: e.g. inverse sampling density
        (:func:`operators.habitat.validate.density_weights`).
        """
        if not (isinstance(self.C, (int, float)) and self.C > 0):
            raise ValueError(f"C must be a number > 0, got {self.C!r}")
        if self.calibration not in ("prior", "none"):
            raise ValueError(f"calibration must be 'prior' or 'none', got {self.calibration!r}")
        X, y = validate_data(self, X, y, ensure_all_finite="allow-nan", y_numeric=False)
        check_classification_targets(y)
        names = self._names(X.shape[1])
        terms = expand_names(names, self.quadratic)
        w = np.ones(len(y)) if sample_weight is None else np.asarray(sample_weight, float)
        if w.shape != (len(y),) or not np.all(np.isfinite(w) & (w >= 0)):
            raise ValueError("sample_weight must be (n,) finite and >= 0")
        ok = ~np.isnan(X).any(axis=1)
        self.n_dropped_ = int((~ok).sum())
        X, y, w = X[ok], y[ok], w[ok]
        classes = np.unique(y)
        if classes.size > 2:
            raise ValueError("Only binary classification is supported. "
                             f"HabitatClassifier got {classes.size} classes")
        if classes.size < 2:
            raise ValueError(
                f"need samples of 2 classes to fit, got 1 class {classes.tolist()} "
                f"in {y.size} rows (no fish seen, or fish everywhere)")
        # A canonical row order: the solver's sums, and so its last bits, follow the order.
        yi = np.searchsorted(classes, y)
        order = np.lexsort(tuple(X[:, j] for j in range(X.shape[1] - 1, -1, -1)) + (w, yi))
        X, y, w, yi = X[order], y[order], w[order], yi[order]
        Z = self._expand(X, names)
        scaler = StandardScaler().fit(Z, sample_weight=w)
        lr = LogisticRegression(C=float(self.C), class_weight=self.class_weight,
                                max_iter=self.max_iter)
        lr.fit(scaler.transform(Z), y, sample_weight=w)
        self.classes_ = lr.classes_
        self.feature_names_ = list(names)
        self.terms_ = terms
        self.mean_ = scaler.mean_.astype(np.float64)
        self.scale_ = scaler.scale_.astype(np.float64)
        self.coef_ = lr.coef_.ravel().astype(np.float64)
        self.prior_shift_ = self._prior_shift(yi, w) if self.calibration == "prior" else 0.0
        self.intercept_ = float(lr.intercept_[0]) + self.prior_shift_
        self.n_iter_ = lr.n_iter_
        self.n_train_ = int(y.size)
        self.n_positive_ = int((yi == 1).sum())
        return self

    def _prior_shift(self, yi, w) -> float:
        """logit(prevalence) - logit(prevalence the weighted fit saw)."""
        cw = self.class_weight
        if cw is None:
            return 0.0
        if cw == "balanced":
            # As scikit-learn's "balanced" with sample weights: by weighted counts.
            cls_w = w.sum() / (2.0 * np.array([w[yi == 0].sum(), w[yi == 1].sum()]))
        else:
            cls_w = np.array([cw.get(c, 1.0) for c in self.classes_], float) \
                if isinstance(cw, dict) else np.ones(2)
        pos, neg = w[yi == 1].sum(), w[yi == 0].sum()
        return float(np.log(pos / neg) - np.log(cls_w[1] * pos / (cls_w[0] * neg)))

    def _names(self, n_features: int) -> list[str]:
        if isinstance(self.feature_names, str):
            if self.feature_names != "positional":
                raise ValueError(f"feature_names must be a list of names or 'positional', "
                                 f"got {self.feature_names!r}")
            return [f"x{i}" for i in range(n_features)]
        if self.feature_names is None:
            if hasattr(self, "feature_names_in_"):
                return [str(c) for c in self.feature_names_in_]
            raise ValueError(
                f"X has {n_features} unnamed columns: give feature_names (or a DataFrame "
                "with named columns, or feature_names='positional')")
        names = list(self.feature_names)
        if len(names) != n_features:
            raise ValueError(f"feature_names has {len(names)} names but X has "
                             f"{n_features} columns")
        return names

    def _expand(self, X, names) -> np.ndarray:
        """The model's terms from its inputs: the columns, then the squares asked for."""
        quad = set(self.quadratic)
        sq = [j for j, n in enumerate(names) if n in quad]
        return np.column_stack([X] + [X[:, j] ** 2 for j in sq]) if sq else X

    def predict_proba(self, X) -> np.ndarray:
        """(n, 2) probabilities of ``classes_`` (NaN rows where a feature is NaN)."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, ensure_all_finite="allow-nan")
        Z = self._expand(X, self.feature_names_)
        p = probability(Z, self.mean_, self.scale_, self.coef_, self.intercept_)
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
            boat=boat, t=t, feature_names=list(self.terms_),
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
        inputs = [n for n in msg.feature_names if not n.endswith(SQUARED)]
        quad = [n[: -len(SQUARED)] for n in msg.feature_names if n.endswith(SQUARED)]
        if list(msg.feature_names) != expand_names(inputs, quad):
            raise ValueError(f"HabitatModel terms {msg.feature_names} are not inputs then "
                             "squares of inputs")
        m = cls(feature_names=inputs, C=msg.c, quadratic=tuple(quad))
        m.classes_ = np.array([0, 1])
        m.feature_names_ = inputs
        m.terms_ = list(msg.feature_names)
        m.mean_ = np.asarray(msg.mean, dtype=np.float64)
        m.scale_ = scale
        m.coef_ = np.asarray(msg.coef, dtype=np.float64)
        m.intercept_ = float(msg.intercept)
        m.prior_shift_ = 0.0  # already in the stored intercept
        m.n_train_ = msg.n_train
        m.n_positive_ = msg.n_positive
        m.n_dropped_ = 0
        m.n_features_in_ = len(inputs)
        return m
