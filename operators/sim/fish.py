"""Hidden fish truth: a logistic habitat function realised as fish schools.

The truth is ``p(x) = sigmoid(w . z(x) + b)`` where ``z`` are the water
parameters (pH, temperature, DO, turbidity) standardised by their mean and
standard deviation over the lake at ``t = 0``. The coefficients ``w`` are
seeded, of mixed signs, and ``b`` is set so that ``target_frac`` of the lake
has ``p > 0.5``; draws are repeated (deterministically) until the
``p > 0.5`` region splits into at least ``min_hotspots`` separate hotspots.

Schools are placed by sampling the grid with probability proportional to
``p`` (density ``schools_per_ha`` where ``p = 1``), at a depth between the
surface and the bottom, and wander slowly on small ellipses around their home.

The truth (coefficients, ``p`` on the grid, hotspot centres) is for tests,
the benchmark and the report only; the habitat model must never see it.
"""

from __future__ import annotations

import msgspec
import numpy as np
from scipy import ndimage

from operators.domain.area import Area, grid_points

from .bathymetry import Bathymetry
from .fields import WaterFields

#: The water parameters the truth depends on, in coefficient order.
FEATURES = ("ph", "temp_c", "do_mgl", "turbidity_ntu")


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=float)))


class FishParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the fish truth.

    Parameters
    ----------
    target_frac : float
        Fraction of the lake area with ``p > 0.5`` (the base rate), 0.1-0.25 is sensible.
    min_hotspots : int
        Separate ``p > 0.5`` regions wanted (each at least ``min_hotspot_m2``).
    min_hotspot_m2 : float
        Smallest region that counts as a hotspot, m^2.
    coef_min, coef_max : float
        Range of the coefficients' magnitudes (per standard deviation).
    schools_per_ha : float
        School density where ``p = 1``, per hectare.
    school_radius_m : (float, float)
        Range of school radii, metres.
    wander_m : float
        Largest wander amplitude of a school around its home, metres.
    cell_m : float
        Grid cell used for the truth and for sampling, metres.
    attempts : int
        Coefficient draws tried before taking the one with most hotspots.
    """

    target_frac: float = 0.17
    min_hotspots: int = 3
    min_hotspot_m2: float = 150.0
    coef_min: float = 1.2
    coef_max: float = 2.8
    schools_per_ha: float = 100.0
    school_radius_m: tuple[float, float] = (1.0, 4.0)
    wander_m: float = 6.0
    cell_m: float = 2.0
    attempts: int = 40

    def __post_init__(self):
        if not 0.0 < self.target_frac < 1.0:
            raise ValueError(f"target_frac must be in (0, 1), got {self.target_frac}")
        if not 0 < self.coef_min <= self.coef_max:
            raise ValueError("need 0 < coef_min <= coef_max")
        if self.schools_per_ha < 0 or self.wander_m < 0:
            raise ValueError("schools_per_ha and wander_m must be >= 0")
        lo, hi = self.school_radius_m
        if not 0 < lo <= hi:
            raise ValueError("school_radius_m must be (low, high) with 0 < low <= high")
        if not self.cell_m > 0 or self.attempts < 1 or self.min_hotspots < 1:
            raise ValueError("cell_m must be > 0, attempts and min_hotspots >= 1")


class FishTruth(msgspec.Struct, frozen=True):
    """The hidden habitat function (for tests and reports).

    Attributes
    ----------
    feature_names : list of str
    mean, scale : list of float
        Standardisation of the features over the lake at t = 0.
    coef : list of float
        Coefficients per standardised feature.
    intercept : float
    hotspots_en : list of (east_m, north_m)
        p-weighted centres of the ``p > 0.5`` regions, largest first.
    hotspot_area_m2 : list of float
    frac_above_half : float
        Fraction of the lake area with p > 0.5.
    """

    feature_names: list[str]
    mean: list[float]
    scale: list[float]
    coef: list[float]
    intercept: float
    hotspots_en: list[tuple[float, float]]
    hotspot_area_m2: list[float]
    frac_above_half: float

    def logit(self, values: dict) -> np.ndarray:
        """``w . z + b`` for a dict of water arrays (keys ``feature_names``)."""
        z = [(np.asarray(values[k], dtype=float) - m) / s
             for k, m, s in zip(self.feature_names, self.mean, self.scale)]
        return sum(w * zi for w, zi in zip(self.coef, z)) + self.intercept

    def probability(self, values: dict) -> np.ndarray:
        """Fish occurrence probability for a dict of water arrays."""
        return sigmoid(self.logit(values))


def _hotspots(mask: np.ndarray, p: np.ndarray, ee, nn, cell_m: float, min_m2: float):
    lab, k = ndimage.label(mask)
    out = []
    for i in range(1, k + 1):
        sel = lab == i
        area = float(sel.sum() * cell_m**2)
        if area < min_m2:
            continue
        w = p[sel]
        out.append((area, (float(np.sum(ee[sel] * w) / w.sum()),
                           float(np.sum(nn[sel] * w) / w.sum()))))
    out.sort(key=lambda a: -a[0])
    return out


def make_truth(lake: Area, fields: WaterFields, params: FishParams = FishParams(),
               seed: int = 0) -> tuple[FishTruth, dict]:
    """Draw the hidden logistic truth for a lake.

    Returns
    -------
    truth : FishTruth
    grid : dict
        ``east_m``, ``north_m``, ``water`` (bool), ``p`` (NaN on land): the
        truth on the ``cell_m`` grid at t = 0.
    """
    ee, nn, water = grid_points(lake, params.cell_m)
    vals = fields.sample(ee[water], nn[water], 0.0)
    mean = [float(np.mean(vals[k])) for k in FEATURES]
    scale = [float(max(np.std(vals[k]), 1e-9)) for k in FEATURES]
    z = np.stack([(vals[k] - m) / s for k, m, s in zip(FEATURES, mean, scale)])
    rng = np.random.default_rng([seed, 0xF15])
    best = None
    for _ in range(params.attempts):
        mag = rng.uniform(params.coef_min, params.coef_max, len(FEATURES))
        signs = rng.choice([-1.0, 1.0], len(FEATURES))
        if np.all(signs == signs[0]):  # mixed signs: some water the fish avoid
            signs[rng.integers(len(FEATURES))] *= -1.0
        w = mag * signs
        s = w @ z
        b = -float(np.quantile(s, 1.0 - params.target_frac))
        p_w = sigmoid(s + b)
        p = np.full(ee.shape, np.nan)
        p[water] = p_w
        spots = _hotspots(water & (np.nan_to_num(p) > 0.5), np.nan_to_num(p), ee, nn,
                          params.cell_m, params.min_hotspot_m2)
        if best is None or len(spots) > len(best[3]):
            best = (w, b, p, spots)
        if len(spots) >= params.min_hotspots:
            break
    w, b, p, spots = best
    frac = float(np.mean(p[water] > 0.5))
    truth = FishTruth(feature_names=list(FEATURES), mean=mean, scale=scale,
                      coef=[float(x) for x in w], intercept=b,
                      hotspots_en=[c for _, c in spots],
                      hotspot_area_m2=[a for a, _ in spots], frac_above_half=frac)
    return truth, {"east_m": ee, "north_m": nn, "water": water, "p": p}


class FishSchools:
    """Fish schools drawn from the truth; positions are a pure function of time.

    Attributes (arrays, one entry per school)
    -----------------------------------------
    home_e, home_n : home position, metres
    depth_m : depth of the school's centre below the surface, metres
    radius_m : horizontal radius, metres
    thickness_m : vertical extent, metres
    n_fish : fish in the school
    """

    def __init__(self, grid: dict, bathy: Bathymetry, params: FishParams = FishParams(),
                 seed: int = 0):
        rng = np.random.default_rng([seed, 0x5C400])
        water = grid["water"]
        p = np.where(water, np.nan_to_num(grid["p"]), 0.0).ravel()
        cell = params.cell_m
        expected = p.sum() * cell**2 / 1e4 * params.schools_per_ha
        n = int(rng.poisson(expected)) if p.sum() > 0 else 0
        idx = rng.choice(p.size, size=n, p=p / p.sum()) if n else np.zeros(0, int)
        self.home_e = grid["east_m"].ravel()[idx] + rng.uniform(-cell / 2, cell / 2, n)
        self.home_n = grid["north_m"].ravel()[idx] + rng.uniform(-cell / 2, cell / 2, n)
        bottom = np.maximum(bathy.depth_m(self.home_e, self.home_n), 0.6)
        self.thickness_m = rng.uniform(0.4, 1.5, n)
        top = 0.3 + self.thickness_m / 2
        low = np.maximum(bottom - 0.2 - self.thickness_m / 2, top)
        self.depth_m = np.minimum(top + rng.uniform(0, 1, n) * (low - top), bottom * 0.9)
        lo, hi = params.school_radius_m
        self.radius_m = rng.uniform(lo, hi, n)
        self.n_fish = np.maximum(3, rng.lognormal(np.log(25.0), 0.8, n)).astype(int)
        self._amp = rng.uniform(0.0, params.wander_m, (n, 2))
        self._omega = 2 * np.pi / rng.uniform(600.0, 2400.0, (n, 2))
        self._phase = rng.uniform(0.0, 2 * np.pi, (n, 2))
        self._bathy = bathy

    def __len__(self) -> int:
        return int(self.home_e.size)

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """School centres at mission time ``t_s``: east, north metres.

        A school whose wander would take it onto land stays at its home.
        """
        arg = self._omega * t_s + self._phase
        e = self.home_e + self._amp[:, 0] * (np.sin(arg[:, 0]) - np.sin(self._phase[:, 0]))
        n = self.home_n + self._amp[:, 1] * (np.sin(arg[:, 1]) - np.sin(self._phase[:, 1]))
        wet = self._bathy.lake.contains(e, n) if len(self) else np.zeros(0, bool)
        return np.where(wet, e, self.home_e), np.where(wet, n, self.home_n)
