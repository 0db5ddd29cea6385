"""Down-looking sonar model: which schools are in the beam, and echogram pings.

The transducer looks straight down with a conical beam (full angle
``beam_deg``, -3 dB at its edge), so the footprint radius at depth ``d`` is
``d * tan(beam / 2)``. A school (a disc of radius ``R`` at depth ``d``) is in
the beam when its centre is within ``d * tan(beam / 2) + R`` horizontally and
above the bottom. Its echo strength is ``ts_fish_db + 10 log10(n_fish)``
minus the beam-pattern loss ``3 (theta / half)^2`` dB at the off-axis angle of
its nearest edge; a detection is reported with probability ``p_detect``.

A ping is an echogram column from the surface down to ``max_range_m`` in
``bin_m`` bins (dB): a noise floor with Gaussian jitter, transducer ring-down
near the surface, a Gaussian echo for each school in the beam at its depth,
and a strong bottom echo at the bathymetry depth with a decaying tail
(echoes add in linear power).
"""

from __future__ import annotations

import math
from typing import Optional

import msgspec
import numpy as np

from .bathymetry import Bathymetry
from .fish import FishSchools


class SonarParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of the sonar.

    Parameters
    ----------
    beam_deg : float
        Full cone angle, degrees.
    p_detect : float
        Probability that a school in the beam is reported per ping.
    ts_fish_db : float
        Target strength of one fish, dB.
    max_range_m, bin_m : float
        Echogram range and bin size, metres.
    noise_floor_db, noise_sd_db : float
        Echogram noise level and jitter, dB.
    bottom_db : float
        Peak echo of the bottom, dB.
    depth_noise_m : float
        Standard deviation of the reported depth, metres.
    """

    beam_deg: float = 20.0
    p_detect: float = 0.9
    ts_fish_db: float = -42.0
    max_range_m: float = 15.0
    bin_m: float = 0.1
    noise_floor_db: float = -85.0
    noise_sd_db: float = 2.0
    bottom_db: float = -12.0
    depth_noise_m: float = 0.03

    def __post_init__(self):
        if not 0 < self.beam_deg < 90:
            raise ValueError(f"beam_deg must be in (0, 90), got {self.beam_deg}")
        if not 0 <= self.p_detect <= 1:
            raise ValueError(f"p_detect must be in [0, 1], got {self.p_detect}")
        if not (0 < self.bin_m < self.max_range_m):
            raise ValueError("need 0 < bin_m < max_range_m")
        if self.noise_sd_db < 0 or self.depth_noise_m < 0:
            raise ValueError("noise_sd_db and depth_noise_m must be >= 0")


class Detection(msgspec.Struct, frozen=True):
    """One school in the beam: which, where, how strong."""

    school: int
    depth_m: float
    strength_db: float
    offset_m: float  # horizontal distance boat -> school centre


def schools_in_beam(east_m: float, north_m: float, t_s: float, schools: FishSchools,
                    bathy: Bathymetry, params: SonarParams = SonarParams(),
                    bottom_m: Optional[float] = None,
                    transducer_depth_m: float = 0.0) -> list[Detection]:
    """Every school inside the beam of a transducer at ``east_m``, ``north_m`` (no misses).

    ``bottom_m`` is the depth under it when the caller already has it;
    ``transducer_depth_m`` is its depth below the waterline, m (the boat's
    ``sensors.sounder.depth_m``): a school above it is not seen.
    """
    if not len(schools):
        return []
    se, sn = schools.positions(t_s)
    rho = np.hypot(se - east_m, sn - north_m)
    half = math.radians(params.beam_deg / 2)
    bottom = float(bathy.depth_m(east_m, north_m)) if bottom_m is None else bottom_m
    d = np.minimum(schools.depth_m, max(bottom - 0.1, 0.0))
    hit = (rho < d * math.tan(half) + schools.radius_m) & (d > transducer_depth_m)
    out = []
    for i in np.flatnonzero(hit):
        theta = math.atan2(max(rho[i] - schools.radius_m[i], 0.0), d[i])
        strength = (params.ts_fish_db + 10 * math.log10(schools.n_fish[i])
                    - 3.0 * (theta / half) ** 2)
        out.append(Detection(school=int(i), depth_m=float(d[i]), strength_db=float(strength),
                             offset_m=float(rho[i])))
    return out


def detect_fish(east_m: float, north_m: float, t_s: float, schools: FishSchools,
                bathy: Bathymetry, rng: np.random.Generator,
                params: SonarParams = SonarParams(),
                hits: Optional[list[Detection]] = None,
                transducer_depth_m: float = 0.0) -> list[Detection]:
    """Schools the sonar reports on one ping (each in-beam school with ``p_detect``).

    ``hits`` are the in-beam schools when the caller already has them.
    """
    if hits is None:
        hits = schools_in_beam(east_m, north_m, t_s, schools, bathy, params,
                               transducer_depth_m=transducer_depth_m)
    return [h for h in hits if rng.random() < params.p_detect]


def _db_add(a_db: np.ndarray, b_db: np.ndarray) -> np.ndarray:
    return 10.0 * np.log10(10 ** (a_db / 10.0) + 10 ** (b_db / 10.0))


def echogram_ping(east_m: float, north_m: float, t_s: float, schools: FishSchools,
                  bathy: Bathymetry, rng: np.random.Generator,
                  params: SonarParams = SonarParams(),
                  hits: Optional[list[Detection]] = None,
                  bottom_m: Optional[float] = None,
                  transducer_depth_m: float = 0.0) -> np.ndarray:
    """One echogram column (dB per bin from the surface; bin ``k`` covers ``[k, k+1) * bin_m``).

    ``hits`` (in-beam schools) and ``bottom_m`` may be passed when already known;
    the transducer's ring-down starts ``transducer_depth_m`` below the surface.
    """
    nb = int(round(params.max_range_m / params.bin_m))
    z = (np.arange(nb) + 0.5) * params.bin_m
    amp = params.noise_floor_db + rng.normal(0.0, params.noise_sd_db, nb)
    below_tx = z - transducer_depth_m
    ring = np.where(below_tx >= 0, -30.0 - 60.0 * below_tx, params.noise_floor_db)
    amp = _db_add(amp, ring)
    bottom = float(bathy.depth_m(east_m, north_m)) if bottom_m is None else bottom_m
    if hits is None:
        hits = schools_in_beam(east_m, north_m, t_s, schools, bathy, params, bottom,
                               transducer_depth_m)
    for det in hits:
        sigma = max(schools.thickness_m[det.school] / 2.0, params.bin_m)
        echo = det.strength_db - 0.5 * ((z - det.depth_m) / sigma) ** 2 * (10 / math.log(10))
        amp = _db_add(amp, echo)
    if 0 < bottom < params.max_range_m:
        dz = z - bottom
        # Sharp leading edge, slow decay into the sediment.
        echo = np.where(dz < 0, params.bottom_db - 400.0 * dz**2, params.bottom_db - 25.0 * dz)
        amp = _db_add(amp, echo)
    return amp
