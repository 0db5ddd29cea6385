"""Probability surfaces: interpolate the water fields on a grid, pass them through the model.

For one ROI:

1. each water parameter is interpolated on a regular east/north grid by
   **Gaussian-process regression** (scikit-learn; kernel
   ``constant * RBF + white noise``, length scale fitted by maximum
   likelihood within ``[cell_m, 10 * radius]``, targets normalised). A GP
   gives a mean *and* a predictive sd that grows away from the samples —
   inverse-distance weighting gives no such thing;
2. ``p_fish`` on the grid is the model at the GP mean (plug-in);
3. the **uncertainty layer** ``sd`` is the standard deviation of the model's
   probability over ``n_draws`` Monte Carlo draws of the fields from their
   GP predictive distributions (independent per feature and per cell: it
   ignores correlation between features, which makes it a per-cell, not a
   joint, uncertainty). It is large where data are sparse *and* where the
   model is steep.

Grid convention (:class:`Grid`): ``east0_m, north0_m`` is the centre of cell
(0, 0), the south-west corner cell; cell ``(iy, ix)`` is at
``east0 + ix * cell_m, north0 + iy * cell_m``; arrays are ``(ny, nx)``,
row-major with the north index major — as in
:class:`oboat.messages.ProbabilityMap`. The grid is the square around the ROI
circle; cells outside the circle are kept (their ``sd`` shows the
extrapolation).

Fitting cost is cubic in the samples, so at most ``max_points`` samples per
ROI are used (evenly spaced in sample order, which along a zig-zag keeps the
spatial coverage).
"""

from __future__ import annotations

import warnings
import msgspec
import numpy as np
from scipy.optimize import minimize
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from threadpoolctl import threadpool_limits

from oboat.messages import ProbabilityMap, Roi
from operators.geodesy import LocalFrame

from .model import HabitatClassifier


#: Likelihood-optimiser iterations per field (a fit converges in about 20).
_GP_MAX_ITER = 60


class Grid(msgspec.Struct, frozen=True):
    """A regular grid: centre of cell (0, 0), cell size and shape (metres)."""

    east0_m: float
    north0_m: float
    cell_m: float
    nx: int
    ny: int

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres, flattened row-major (north index major): (ny*nx,) each."""
        e = self.east0_m + self.cell_m * np.arange(self.nx)
        n = self.north0_m + self.cell_m * np.arange(self.ny)
        ee, nn = np.meshgrid(e, n)  # (ny, nx)
        return ee.ravel(), nn.ravel()


def grid_around(center_e_m: float, center_n_m: float, radius_m: float, cell_m: float,
                max_cells: int = 250_000) -> Grid:
    """The grid of ``cell_m`` cells covering the square around a circle."""
    if not (cell_m > 0 and radius_m > 0):
        raise ValueError(f"cell_m and radius_m must be > 0, got {cell_m}, {radius_m}")
    n = int(np.ceil(2 * radius_m / cell_m))
    if n * n > max_cells:
        raise ValueError(f"grid of {n} x {n} cells exceeds {max_cells}: use a larger cell_m")
    half = (n - 1) / 2 * cell_m
    return Grid(east0_m=center_e_m - half, north0_m=center_n_m - half, cell_m=cell_m,
                nx=n, ny=n)


def interpolate_fields(east_m, north_m, values, query_e_m, query_n_m, *,
                       length_scale_m: float = 20.0, bounds_m=(1.0, 1000.0),
                       max_points: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """GP regression of each column of ``values`` at query points.

    Parameters
    ----------
    east_m, north_m : (n,) sample positions, m
    values : (n, f) samples (NaN where a probe gave nothing)
    query_e_m, query_n_m : (q,) query points, m
    length_scale_m, bounds_m : initial RBF length scale and its bounds, m
    max_points : int
        At most this many samples per feature (evenly spaced in sample order).

    Returns
    -------
    mean, sd : (q, f)
    """
    e = np.asarray(east_m, float)
    n = np.asarray(north_m, float)
    V = np.asarray(values, float).reshape(len(e), -1)
    Q = np.column_stack([np.asarray(query_e_m, float), np.asarray(query_n_m, float)])
    mean = np.empty((len(Q), V.shape[1]))
    sd = np.empty_like(mean)
    for j in range(V.shape[1]):
        ok = np.isfinite(V[:, j]) & np.isfinite(e) & np.isfinite(n)
        idx = np.flatnonzero(ok)
        if idx.size < 3:
            raise ValueError(f"feature column {j}: {idx.size} usable samples, need >= 3")
        if idx.size > max_points:
            idx = idx[np.linspace(0, idx.size - 1, max_points).round().astype(int)]
        P = np.column_stack([e[idx], n[idx]])
        y = V[idx, j]
        # The noise floor (0.1 % of the normalised variance) keeps the likelihood
        # well conditioned: near-noiseless data otherwise drive the optimiser
        # into thousands of evaluations.
        kernel = ConstantKernel(1.0, (1e-2, 1e2)) * RBF(
            np.clip(length_scale_m, *bounds_m), bounds_m) + WhiteKernel(0.05, (1e-3, 1.0))
        gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=0,
                                      optimizer=_bounded_lbfgs)
        # Matrices of a few hundred rows gain nothing from BLAS threads, which
        # only contend with the other operators for the boat's two cores.
        with warnings.catch_warnings(), threadpool_limits(limits=1, user_api="blas"):
            # A length scale at its bound is a fact about the data, not an error.
            warnings.simplefilter("ignore", ConvergenceWarning)
            gp.fit(P, y)
            m, s = gp.predict(Q, return_std=True)
        mean[:, j] = m
        sd[:, j] = s
    return mean, sd


def _bounded_lbfgs(obj_func, initial_theta, bounds):
    """L-BFGS-B on the GP's negative log-likelihood with an iteration cap."""
    res = minimize(obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds,
                   options={"maxiter": _GP_MAX_ITER})
    return res.x, res.fun


def propagate(model: HabitatClassifier, mean, sd, *, n_draws: int = 64,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Plug-in probability at ``mean`` and its Monte Carlo sd under ``N(mean, sd)``.

    Returns ``p (q,)`` and ``sd_p (q,)``.
    """
    mean = np.asarray(mean, float)
    sd = np.asarray(sd, float)
    p = model.p_fish(mean)
    if n_draws < 2:
        return p, np.zeros_like(p)
    rng = np.random.default_rng(seed)
    draws = mean[None] + sd[None] * rng.standard_normal((n_draws,) + mean.shape)
    pd = model.p_fish(draws.reshape(-1, mean.shape[1])).reshape(n_draws, -1)
    return p, pd.std(axis=0, ddof=1)


def fit_probability_map(model: HabitatClassifier, frame: LocalFrame, roi: Roi, east_m, north_m,
                        X, *, cell_m: float = 5.0, boat: str, t: float, n_draws: int = 64,
                        seed: int = 0, max_points: int = 300,
                        margin_m: float = 0.0) -> ProbabilityMap:
    """The probability map of one ROI from its samples.

    Parameters
    ----------
    model : fitted HabitatClassifier
    frame : LocalFrame of ``east_m, north_m``
    roi : the circle (lat/lon, radius)
    east_m, north_m, X : (n,), (n,), (n, f) the samples used to interpolate
    cell_m : grid cell, m
    margin_m : grid extends this far beyond the circle, m
    """
    ce, cn = frame.to_local(roi.lat_deg, roi.lon_deg)
    grid = grid_around(float(ce), float(cn), roi.radius_m + margin_m, cell_m)
    qe, qn = grid.points()
    mean, sd = interpolate_fields(east_m, north_m, X, qe, qn,
                                  length_scale_m=max(cell_m, roi.radius_m / 2),
                                  bounds_m=(cell_m, 10 * max(roi.radius_m, cell_m)),
                                  max_points=max_points)
    p, sp = propagate(model, mean, sd, n_draws=n_draws, seed=seed)
    return ProbabilityMap(
        boat=boat, t=t, roi_id=roi.roi_id, lat0_deg=frame.lat0_deg, lon0_deg=frame.lon0_deg,
        cell_m=cell_m, nx=grid.nx, ny=grid.ny, east0_m=grid.east0_m, north0_m=grid.north0_m,
        p_fish=[float(v) for v in p], sd=[float(v) for v in sp])


def map_to_arrays(msg: ProbabilityMap) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A ProbabilityMap as arrays: ``east (nx,), north (ny,), p (ny, nx), sd (ny, nx)``.

    East/north are cell centres in the frame at ``(lat0_deg, lon0_deg)``.
    """
    if msg.nx <= 0 or msg.ny <= 0 or len(msg.p_fish) != msg.nx * msg.ny:
        raise ValueError(f"map {msg.roi_id}: {len(msg.p_fish)} values for {msg.ny} x {msg.nx}")
    if msg.sd and len(msg.sd) != msg.nx * msg.ny:
        raise ValueError(f"map {msg.roi_id}: {len(msg.sd)} sd values for {msg.ny} x {msg.nx}")
    east = msg.east0_m + msg.cell_m * np.arange(msg.nx)
    north = msg.north0_m + msg.cell_m * np.arange(msg.ny)
    p = np.asarray(msg.p_fish, float).reshape(msg.ny, msg.nx)
    sd = (np.asarray(msg.sd, float).reshape(msg.ny, msg.nx) if msg.sd
          else np.full((msg.ny, msg.nx), np.nan))
    return east, north, p, sd


def grid_of(msg: ProbabilityMap) -> Grid:
    """The :class:`Grid` of a ProbabilityMap."""
    return Grid(east0_m=msg.east0_m, north0_m=msg.north0_m, cell_m=msg.cell_m,
                nx=msg.nx, ny=msg.ny)


def inside_circle(east_m, north_m, center_e_m: float, center_n_m: float,
                  radius_m: float) -> np.ndarray:
    """Boolean mask of points within a circle."""
    return np.hypot(np.asarray(east_m, float) - center_e_m,
                    np.asarray(north_m, float) - center_n_m) <= radius_m


__all__ = ["Grid", "grid_around", "interpolate_fields", "propagate", "fit_probability_map",
           "map_to_arrays", "grid_of", "inside_circle"]
