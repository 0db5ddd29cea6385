"""The mission report: ``report.html`` + PNG maps and a metrics table, from the mission store.

``make_report(db_path, out_dir, area=None)`` reads a mission file written by
the recorder and writes, in ``out_dir``:

- ``route.png``: planned stage-1/stage-2 routes vs the driven GPS track
  (and the simulator's true track when recorded);
- ``water.png``: samples coloured by pH, temperature, DO and turbidity;
- ``fish.png``: fish events on the track;
- ``rois.png``: ROI circles and the stage-2 route;
- ``maps.png``: the latest probability surface of each ROI (when any);
- ``report.html``: sections ``route``, ``water``, ``fish``, ``rois``,
  ``maps``, ``metrics`` (stable ids) with the figures, the metrics table
  (duration, distance driven, energy used, samples, fish events, plans,
  model metrics with confusion matrices) and the event log.

Maps are in local east/north metres around the area's origin when ``area``
(the mission's :class:`operators.domain.area.Area`: its shoreline and every
island are drawn on every map) is given, else around the first recorded
position. Pure except for matplotlib (Agg).
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from oboat import messages as m
from oboat.mission_outcome import outcome_lines, stage2_outcome
from operators.geodesy import LocalFrame
from operators.recorder.store import MissionStore

from . import scene
from .odometer import DEADBAND_M, WINDOW_S, odometer_m

SECTIONS = ("route", "water", "fish", "rois", "maps", "metrics")


class MissionData:
    """What the report needs from a store, decoded once.

    Attributes are lists of messages in time order (``fixes`` only those
    with a fix), the latest plan per stage, the latest map per ROI and the
    latest metrics per name.
    """

    def __init__(self, store: MissionStore):
        self.mission = store.mission() or {}
        self.time_range = store.time_range()
        #: Times in the report count from the first message (a field store's t is UTC epoch s).
        self.t0 = self.time_range[0] if self.time_range else 0.0
        self.fixes = [f for f in store.messages("GpsFix") if f.fix_quality > 0]
        self.truth = store.messages("TruePose")
        self.samples = store.messages("WaterSample")
        self.fish = store.messages("FishEvent")
        self.battery = store.messages("Battery")
        self.events = store.messages("Event")
        self.all_plans = store.messages("StagePlan")
        self.plans: dict[int, m.StagePlan] = {p.stage: p for p in self.all_plans}
        self.statuses = store.messages("MissionStatus")
        self.roiset: Optional[m.RoiSet] = store.last("RoiSet")
        self.maps: dict[int, m.ProbabilityMap] = {p.roi_id: p for p in store.messages("ProbabilityMap")}
        self.metrics: dict[str, m.Metrics] = {x.name: x for x in store.messages("Metrics")}
        #: The stage-1 model's predictions at the held-out stage-2 samples inside the ROIs.
        self.heldout: Optional[m.SitePredictions] = next(
            (s for s in reversed(store.messages("SitePredictions")) if s.stage == 2), None)
        self.n_messages = store.count()

    @property
    def rois(self) -> list[m.Roi]:
        """The ROIs of the stage-2 plan, else of the last RoiSet."""
        if 2 in self.plans and self.plans[2].rois:
            return list(self.plans[2].rois)
        return list(self.roiset.rois) if self.roiset else []

    def first_position(self) -> Optional[tuple[float, float]]:
        for src in (self.fixes, self.truth):
            if src:
                return src[0].lat_deg, src[0].lon_deg
        for p in self.plans.values():
            if p.waypoints:
                return p.waypoints[0].lat_deg, p.waypoints[0].lon_deg
        return None


def mission_metrics(data: MissionData, frame: LocalFrame) -> list[tuple[str, str]]:
    """The report's headline figures as (name, formatted value) rows."""
    rows: list[tuple[str, str]] = []
    if data.mission:
        rows.append(("mission", f"{data.mission.get('name', '')} (seed {data.mission.get('seed')}, "
                                f"boat {data.mission.get('boat')})"))
    if data.time_range:
        rows.append(("duration", f"{data.time_range[1] - data.time_range[0]:.1f} s"))
    # The GPS track's noise is not distance: summed while docked and waiting it was
    # once 23.9 km for 5.0 km driven (operators/viz/odometer.py).
    driven = odometer_m([f.t for f in data.fixes], _track(data.fixes, frame))
    rows.append(("distance driven (GPS, noise filtered)",
                 f"{driven:.1f} m (fixes averaged over {WINDOW_S:g} s, {DEADBAND_M:g} m dead band)"))
    if data.truth:
        rows.append(("distance driven (simulator truth)",
                     f"{scene.track_length_m(_track(data.truth, frame)):.1f} m"))
    if data.battery:
        used = data.battery[0].energy_wh - data.battery[-1].energy_wh
        rows.append(("energy used (battery)", f"{used:.2f} Wh"))
    elif data.truth:
        rows.append(("energy used (truth)", f"{data.truth[0].energy_wh - data.truth[-1].energy_wh:.2f} Wh"))
    rows.append(("water samples", str(len(data.samples))))
    rows.append(("implausible water values", _implausible(data.samples)))
    rows.append(("fish events", str(len(data.fish))))
    for stage, p in sorted(data.plans.items()):
        if stage == 2:
            continue  # every stage-2 plan, below
        rows.append((f"stage {stage} plan", f"{p.length_m:.1f} m, {p.energy_wh:.2f} Wh, "
                                            f"{len(p.waypoints)} waypoints"))
    outcome = stage2_outcome(data.all_plans, data.statuses, data.roiset)
    if outcome.plans or data.plans:
        for line in outcome_lines(outcome):
            name, _, value = line.partition(": ")
            rows.append((name, value))
    if data.statuses:
        last = max(data.statuses, key=lambda s: s.t)
        rows.append(("mission outcome", f"degraded: {outcome.degraded}" if outcome.degraded
                     else f"stage {last.stage} {last.state}"))
    rows.append(("regions of interest", str(len(data.rois))))
    rows.append(("events", str(len(data.events))))
    rows.append(("messages stored", str(data.n_messages)))
    return rows


def _implausible(samples) -> str:
    """Counts of values outside their variable's plausible range (operators/survey/quality.py)."""
    from operators.habitat.features import sample_columns
    from operators.survey.quality import count_flags, flag_implausible

    cols = sample_columns(samples)
    cols.pop("t")
    counts = count_flags(flag_implausible(cols))
    return ", ".join(f"{k}: {v}" for k, v in counts.items()) if counts else "none"


# ------------------------------------------------------------------- figures


def _track(msgs, frame: LocalFrame) -> np.ndarray:
    if not msgs:
        return np.zeros((0, 2))
    return scene.to_local(frame, [x.lat_deg for x in msgs], [x.lon_deg for x in msgs])


def _placed(msgs, data: MissionData, frame: LocalFrame, max_gap_s: float = 10.0) -> np.ndarray:
    """Positions of position-less messages on the GPS track (NaN rows where unknown)."""
    if not data.fixes:
        return np.full((len(msgs), 2), np.nan)
    return scene.interpolate_positions([f.t for f in data.fixes], _track(data.fixes, frame),
                                       [x.t for x in msgs], max_gap_s)


def _base_axes(ax, frame: LocalFrame, area, title: str):
    if area is not None:
        shore, *islands = scene.area_strips(frame, area.rings_deg())
        # gids name the outlines in the figure (and in an SVG of it).
        ax.plot(shore[:, 0], shore[:, 1], color="#5a8cc8", lw=1.0, gid="shoreline")
        for k, ring in enumerate(islands):
            ax.plot(ring[:, 0], ring[:, 1], color="#5a8cc8", lw=1.0, gid=f"island-{k}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def _map_figure(frame: LocalFrame, area, title: str, fixes=(), track_color: str = "0.6"):
    """One map figure (area, axes, title), with the GPS track of ``fixes`` in ``track_color``."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    _base_axes(ax, frame, area, title)
    if fixes:
        tr = _track(fixes, frame)
        ax.plot(tr[:, 0], tr[:, 1], color=track_color, lw=0.8, label="GPS track")
    return fig, ax


def _save_map(fig, ax, path: Path) -> str:
    """:func:`_save` with a legend when anything is labelled."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _fig_route(data, frame, area, out: Path) -> str:
    fig, ax = _map_figure(frame, area, "planned vs driven route")
    styles = {1: dict(color="#3c78dc", ls="--", lw=1.2), 2: dict(color="#c83cc8", ls="--", lw=1.2)}
    for stage, p in sorted(data.plans.items()):
        pts = scene.route_points(frame, p.waypoints)
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], label=f"stage {stage} plan", **styles.get(stage, dict(color="grey")))
    if data.truth:
        tr = _track(data.truth, frame)
        ax.plot(tr[:, 0], tr[:, 1], color="#28b45a", lw=0.8, alpha=0.8, label="true track")
    if data.fixes:
        tr = _track(data.fixes, frame)
        ax.plot(tr[:, 0], tr[:, 1], color="#e6501e", lw=1.0, label="GPS track")
    return _save_map(fig, ax, out / "route.png")


def _fig_water(data, frame, area, out: Path) -> str:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 9))
    pos = _placed(data.samples, data, frame)
    for ax, (param, (label, unit)) in zip(axes.ravel(), scene.WATER_PARAMS.items()):
        _base_axes(ax, frame, area, f"{label}" + (f" ({unit})" if unit else ""))
        v = np.array([scene.water_value(s, param) for s in data.samples]) if data.samples else np.zeros(0)
        ok = np.isfinite(v) & np.isfinite(pos[:, 0]) if len(v) else np.zeros(0, bool)
        if ok.any():
            sc = ax.scatter(pos[ok, 0], pos[ok, 1], c=v[ok], cmap="viridis", s=14)
            fig.colorbar(sc, ax=ax, shrink=0.8)
        else:
            ax.text(0.5, 0.5, "no placed samples", transform=ax.transAxes, ha="center")
    return _save(fig, out / "water.png")


def _fig_fish(data, frame, area, out: Path) -> str:
    fig, ax = _map_figure(frame, area, f"fish events ({len(data.fish)})", data.fixes, "0.6")
    pos = _placed(data.fish, data, frame)
    ok = np.isfinite(pos[:, 0])
    if ok.any():
        ax.scatter(pos[ok, 0], pos[ok, 1], color="#fac800", edgecolor="k", s=40, zorder=3, label="fish event")
    return _save_map(fig, ax, out / "fish.png")


def _fig_rois(data, frame, area, out: Path) -> str:
    fig, ax = _map_figure(frame, area, f"regions of interest ({len(data.rois)})", data.fixes, "0.75")
    strips, labels = scene.roi_strips(frame, data.rois)
    for s, lab in zip(strips, labels):
        ax.plot(s[:, 0], s[:, 1], color="#dc1e1e", lw=1.5)
        c = s[:-1].mean(axis=0)
        ax.annotate(lab, c, ha="center", va="center", fontsize=8)
    if 2 in data.plans:
        pts = scene.route_points(frame, data.plans[2].waypoints)
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], color="#c83cc8", ls="--", lw=1.0, label="stage 2 plan")
    return _save_map(fig, ax, out / "rois.png")


def _fig_maps(data, frame, area, out: Path) -> Optional[str]:
    import matplotlib.pyplot as plt

    maps = [data.maps[k] for k in sorted(data.maps)]
    if not maps:
        return None
    ncol = min(3, len(maps))
    nrow = (len(maps) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.5 * ncol, 4 * nrow), squeeze=False)
    rois = {r.roi_id: r for r in data.rois}
    for ax, pm in zip(axes.ravel(), maps):
        try:
            pts, p = scene.probability_map_points(pm, frame)
        except ValueError as exc:
            ax.text(0.5, 0.5, str(exc), transform=ax.transAxes, ha="center", wrap=True)
            continue
        _base_axes(ax, frame, area, f"roi {pm.roi_id}: P(fish)")
        # Cells are axis-aligned in the map's frame; at lake scale its rotation against ours is
        # negligible, so the grid is drawn as an image over its (converted) extent.
        half = pm.cell_m / 2
        ext = (pts[:, 0].min() - half, pts[:, 0].max() + half, pts[:, 1].min() - half, pts[:, 1].max() + half)
        sc = ax.imshow(p.reshape(pm.ny, pm.nx), origin="lower", extent=ext, cmap="magma", vmin=0, vmax=1,
                       interpolation="nearest")
        pad = 3 * pm.cell_m
        ax.set_xlim(ext[0] - pad, ext[1] + pad)
        ax.set_ylim(ext[2] - pad, ext[3] + pad)
        ax.set_aspect("equal", adjustable="box")  # fixed limits: the box adapts, not the data
        if pm.roi_id in rois:
            s = scene.roi_strips(frame, [rois[pm.roi_id]])[0][0]
            ax.plot(s[:, 0], s[:, 1], color="cyan", lw=1.2)
        fig.colorbar(sc, ax=ax, shrink=0.8)
    for ax in axes.ravel()[len(maps):]:
        ax.axis("off")
    return _save(fig, out / "maps.png")


# ---------------------------------------------------------------------- html


def _table(rows, header=None) -> str:
    e = html.escape
    head = "<tr>" + "".join(f"<th>{e(str(h))}</th>" for h in header) + "</tr>" if header else ""
    body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


def _img(name: Optional[str], alt: str) -> str:
    return f'<img src="{html.escape(name)}" alt="{html.escape(alt)}">' if name else "<p>no data</p>"


#: What each of the habitat model's Metrics measures (docs/habitat.md, "Reading the metrics").
METRIC_MEANING = {
    "cv_grouped": "stage-1 model, cross-validated over 50 m blocks of the stage-1 zig-zag: "
                  "how well the water explains the fish on ground it was not fitted on. "
                  "The figure to trust for stage 1.",
    "cv_random": "the same with random folds: neighbouring samples fall on both sides of a "
                 "fold, so it is optimistic where fish cluster in ways the water does not "
                 "explain; shown beside cv_grouped to make that visible.",
    "heldout_rois": "the stage-1 model scored on the stage-2 samples inside the ROIs, never "
                    "seen in its fit. The ROIs were chosen where it predicted fish, so their "
                    "samples cover a narrow band of high predictions: its AUC ranks within "
                    "that band and is expected to be well below stage 1's (0.5 = no ranking "
                    "left, not a failed model). Its calibration, below, says whether p was right "
                    "on average there.",
    "final": "the model refitted on stages 1 and 2, cross-validated with each ROI as one "
             "group and the rest in 50 m blocks: a whole ROI is left out at a time, so it "
             "is between heldout_rois and cv_grouped.",
}


def calibration_at_rois(sites: Optional[m.SitePredictions], rois: list[m.Roi],
                        frame: LocalFrame) -> list[tuple[str, str, str, str]]:
    """Mean predicted p against the observed fish rate, per ROI and overall.

    Rows (ROI, samples, mean p, observed fish rate) over the held-out sites
    with a known label; a site belongs to the nearest ROI whose circle holds it.
    """
    if sites is None or not sites.p_fish:
        return []
    p = np.asarray(sites.p_fish, float)
    obs = np.asarray(sites.observed if sites.observed else [-1] * len(p), float)
    en = scene.to_local(frame, sites.lat_deg, sites.lon_deg)
    rid = np.full(len(p), -1)
    best = np.full(len(p), np.inf)
    for r in rois:
        c = scene.to_local(frame, [r.lat_deg], [r.lon_deg])[0]
        d = np.hypot(*(en - c).T)
        take = (d <= r.radius_m) & (d < best)
        rid[take], best[take] = r.roi_id, d[take]
    known = obs >= 0
    rows = []
    for label, sel in [*[(str(r.roi_id), rid == r.roi_id) for r in rois],
                       ("all", np.ones(len(p), bool))]:
        sel = sel & known
        if sel.any():
            rows.append((label, str(int(sel.sum())), f"{p[sel].mean():.3f}", f"{obs[sel].mean():.3f}"))
    return rows


def _model_html(data: MissionData, frame: LocalFrame) -> str:
    if not data.metrics:
        return "<p>no model metrics recorded</p>"
    parts = []
    for name, mt in sorted(data.metrics.items()):
        parts.append(f"<h3>model: {html.escape(name)} (t = {mt.t - data.t0:.1f} s)</h3>")
        if name in METRIC_MEANING:
            parts.append(f"<p>{html.escape(METRIC_MEANING[name])}</p>")
        parts.append(_table([(k, f"{v:.4g}") for k, v in sorted(mt.values.items())], ("metric", "value")))
        if mt.confusion:
            n = len(mt.confusion)
            parts.append("<p>confusion matrix (rows: observed, columns: predicted)</p>")
            parts.append(_table([[f"obs {i}"] + list(r) for i, r in enumerate(mt.confusion)],
                                [""] + [f"pred {j}" for j in range(n)]))
        if name == "heldout_rois":
            cal = calibration_at_rois(data.heldout, data.rois, frame)
            if cal:
                parts.append("<p>calibration at the ROIs: the stage-1 model's mean p against "
                             "the fish rate the sonar observed there</p>")
                parts.append(_table(cal, ("ROI", "samples", "mean p", "observed fish rate")))
    return "".join(parts)


_CSS = ("body{font-family:sans-serif;margin:2em;max-width:1100px}img{max-width:100%}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
        "text-align:left}section{margin-bottom:2em}")


def _area_text(area) -> str:
    if area is None:
        return "survey area: not given (no shoreline on the maps)"
    n = area.islands
    return (f"survey area: {html.escape(area.name)}, {area.area_m2:,.0f} m² of water, "
            f"{n} island{'' if n == 1 else 's'}, drawn on every map")


def make_report(db_path: Union[str, Path], out_dir: Union[str, Path], area: Any = None) -> Path:
    """Write the mission report; returns the path of ``report.html``.

    Parameters
    ----------
    db_path : str or Path
        The mission store (opened read-only).
    out_dir : str or Path
        Created when missing; figures are written beside the HTML.
    area : operators.domain.area.Area, optional
        The mission's survey area: its frame is the maps' origin and its
        shoreline and islands are drawn on every map.
    """
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = MissionStore(db_path, readonly=True)
    try:
        data = MissionData(store)
    finally:
        store.close()
    if area is not None:
        frame = area.frame
    else:
        first = data.first_position()
        frame = LocalFrame(*first) if first else LocalFrame(0.0, 0.0)
    figs = {
        "route": _fig_route(data, frame, area, out),
        "water": _fig_water(data, frame, area, out),
        "fish": _fig_fish(data, frame, area, out),
        "rois": _fig_rois(data, frame, area, out),
        "maps": _fig_maps(data, frame, area, out),
    }
    e = html.escape
    title = f"Oboat mission report: {data.mission.get('name', Path(db_path).stem)}"
    n_placed = int(np.isfinite(_placed(data.samples, data, frame)[:, 0]).sum())
    events = [(f"{ev.t - data.t0:.1f}", ev.kind, ev.text, ev.source) for ev in data.events]
    body = [
        f"<h1>{e(title)}</h1>",
        f"<p>origin of the maps: {frame.lat0_deg:.6f}, {frame.lon0_deg:.6f} (lat, lon)</p>",
        f'<p id="area">{_area_text(area)}</p>',
        '<section id="route"><h2>Route: planned vs driven</h2>', _img(figs["route"], "route"), "</section>",
        f'<section id="water"><h2>Water quality</h2><p>{len(data.samples)} samples, {n_placed} placed on '
        "the GPS track by time</p>", _img(figs["water"], "water"), "</section>",
        f'<section id="fish"><h2>Fish events</h2><p>{len(data.fish)} events</p>',
        _img(figs["fish"], "fish"), "</section>",
        '<section id="rois"><h2>Regions of interest</h2>', _img(figs["rois"], "rois"),
        _table([(r.roi_id, f"{r.lat_deg:.6f}", f"{r.lon_deg:.6f}", f"{r.radius_m:.1f}", f"{r.value:.3g}",
                 r.n_sites) for r in data.rois], ("roi", "lat", "lon", "radius (m)", "value", "sites"))
        if data.rois else "<p>no regions of interest</p>", "</section>",
        '<section id="maps"><h2>Probability surfaces</h2>',
        _img(figs["maps"], "probability maps") if figs["maps"] else "<p>no probability maps recorded</p>",
        "</section>",
        '<section id="metrics"><h2>Metrics</h2>', _table(mission_metrics(data, frame), ("figure", "value")),
        _model_html(data, frame), "<h3>events</h3>",
        _table(events, ("t from the first message (s)", "kind", "text", "source")) if events
        else "<p>no events</p>", "</section>",
    ]
    page = (f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{e(title)}</title>"
            f"<style>{_CSS}</style></head><body>{''.join(body)}</body></html>")
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
