"""``oboat analyze STORE --out DIR [--area AREA.geojson]``: model, validation, maps, ROIs, plan.

From a mission store (``oboat import``'s or a mission's):

1. the dataset (:mod:`.dataset`): positions from the track, labels from
   fish events within ``--label-tolerance-s``, implausible values left out
   (counted);
2. the habitat model (:class:`operators.habitat.model.HabitatClassifier`,
   prior-corrected so p_fish is a probability), on ``--features`` (default:
   :func:`.dataset.default_features`), with ``--quadratic`` terms;
3. grouped (spatial blocks sized by :func:`operators.habitat.validate.block_size_m`,
   printed) and random cross-validation side by side, the grouped folds'
   out-of-fold reliability diagram and Brier score;
4. the probability map over the area (:mod:`.maps`) as GeoTIFF and CSV;
5. ROIs (:func:`operators.planner.roi.extract_rois` on the samples' p_fish
   above ``--threshold``, default twice the prevalence) and a stage-2 plan
   (:func:`operators.planner.fine.plan_fine_survey`) from the area's dock,
   or the survey's first fix, within the energy budget of the boat
   (``--boat``, a boat description as ``mission.boat``; default the shipped
   one): its battery less the planner's reserve, at its hotel load.

The area is ``--area`` (a GeoJSON Polygon, as the planner reads them) or,
without it, the convex hull of the samples grown by twice the planner's
margin, which the output says: there is no fallback to a simulator lake.

Outputs in DIR: ``report.html`` (+ PNGs), ``rois.geojson``,
``track.geojson`` (the surveyed track and the stage-2 route),
``p_fish.tif`` and ``p_fish.csv``, ``summary.json``.
"""

from __future__ import annotations

import html
import json
import math
import sys
from pathlib import Path

import numpy as np

from operators.planner.mission import PlannerParams

#: The planner's defaults the plan uses: its margin from the shore and its reserve.
MARGIN_M = PlannerParams().margin_m
RESERVE_FRACTION = PlannerParams().reserve_fraction


def _area(args_area: str, ds, mission_seed: int):
    """(polygon in ds.frame's metres, dock (2,) or None, sentence saying where it came from).

    ``args_area`` is read as a dataflow's ``mission.area`` (a GeoJSON path or a
    simulator lake, shaped by the store's mission seed).
    """
    from shapely.geometry import MultiPoint, Polygon

    if args_area:
        from operators.domain.area import load_area

        lake = load_area(args_area, mission_seed)
        ring = np.asarray(lake.polygon.exterior.coords)
        lat, lon = lake.frame.to_geodetic(ring[:, 0], ring[:, 1])
        e, n = ds.frame.to_local(lat, lon)
        holes = []
        for h in lake.polygon.interiors:
            xy = np.asarray(h.coords)
            hl, hn = lake.frame.to_geodetic(xy[:, 0], xy[:, 1])
            he, hh = ds.frame.to_local(hl, hn)
            holes.append(np.column_stack([he, hh]))
        poly = Polygon(np.column_stack([e, n]), holes)
        dlat, dlon = lake.frame.to_geodetic(*lake.dock_en)
        dock = np.asarray(ds.frame.to_local(dlat, dlon), float)
        return poly, dock, f"area: {args_area}"
    hull = MultiPoint(np.column_stack([ds.east_m, ds.north_m])).convex_hull
    poly = hull.buffer(2 * MARGIN_M)
    return poly, None, ("area: the convex hull of the survey's samples grown by "
                        f"{2 * MARGIN_M:.0f} m (no --area given)")


def _fig_reliability(rel, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    top = max([0.05] + rel["mean_p"] + rel["observed"]) * 1.1
    ax.plot([0, top], [0, top], color="0.6", lw=1, label="calibrated")
    ax.plot(rel["mean_p"], rel["observed"], "o-", label="grouped CV, out of fold")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("mean predicted p_fish (bin)")
    ax.set_ylabel("share of samples with fish (bin)")
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_map(grid, ds, rois, plan_ll, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6))
    ext = [grid.west_deg, grid.west_deg + grid.nx * grid.dlon_deg,
           grid.north_deg - grid.ny * grid.dlat_deg, grid.north_deg]
    im = ax.imshow(grid.p_fish, extent=ext, origin="upper", cmap="viridis", vmin=0,
                   vmax=max(float(np.nanmax(grid.p_fish)) if np.isfinite(grid.p_fish).any() else 1,
                            1e-3))
    fig.colorbar(im, ax=ax, label="p_fish (calibrated)")
    ax.plot(ds.lon_deg, ds.lat_deg, ".", ms=1.5, color="w", alpha=0.5, label="samples")
    fish = ds.label == 1
    ax.plot(ds.lon_deg[fish], ds.lat_deg[fish], "x", ms=4, color="r", label="fish")
    for ring in rois:
        xy = np.asarray(ring)
        ax.plot(xy[:, 0], xy[:, 1], color="orange", lw=1.5)
    if plan_ll:
        xy = np.asarray(plan_ll)
        ax.plot(xy[:, 0], xy[:, 1], color="m", lw=1, label="stage-2 plan")
    ax.set_xlabel("longitude (°, EPSG:4326)")
    ax.set_ylabel("latitude (°)")
    ax.set_aspect(1 / math.cos(math.radians(ds.frame.lat0_deg)))
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def analyze(store_path: str, out_dir: str, *, area: str = "", features=(), quadratic=(),
            threshold=None, label_tolerance_s: float = 5.0, keep_implausible: bool = False,
            cell_m: float = 0.0, seed: int = 0, boat: str = "", say=print) -> dict:
    """Run the analysis (module doc); returns the summary also written to summary.json.

    Raises ValueError with a sentence a user can act on when the store cannot
    be analysed (no fixes, no fish, no feature).
    """
    from operators.habitat.model import HabitatClassifier
    from operators.habitat.validate import (block_size_m, classification_metrics,
                                            cv_predictions, reliability, spatial_blocks)
    from operators.habitat.features import features_matrix
    from operators.domain.boat import load_boat
    from operators.planner.energy import EnergyModel, budget_wh
    from operators.planner.fine import plan_fine_survey
    from operators.planner.roi import extract_rois
    from operators.planner.water import WaterMap
    from operators.recorder.store import MissionStore

    from . import maps
    from .dataset import build_dataset, default_features

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    st = MissionStore(store_path, readonly=True)
    try:
        info = st.mission() or {}
        fixes = st.messages("GpsFix")
        samples = st.messages("WaterSample")
        events = st.messages("FishEvent")
    finally:
        st.close()
    ds = build_dataset(fixes, samples, events, tolerance_s=label_tolerance_s,
                       keep_implausible=keep_implausible)
    say(f"store {store_path}: {ds.n_samples} water samples, {len(fixes)} fixes, "
        f"{ds.n_events} fish events; {ds.n_no_position} samples without a position left out")
    if ds.implausible:
        say("implausible values " + ("kept" if keep_implausible else "left out of the fit")
            + ": " + ", ".join(f"{k}: {v}" for k, v in ds.implausible.items()))
    feats = list(features) or default_features(ds)
    if not feats:
        raise ValueError("no variable is in most samples: give --features")
    missing = [f for f in feats if f not in ds.columns]
    if missing:
        raise ValueError(f"features {missing} are not in the store; it has {sorted(ds.columns)}")
    X = features_matrix(ds.columns, feats)
    ok = np.isfinite(X).all(axis=1)
    X, y = X[ok], ds.label[ok]
    e, n = ds.east_m[ok], ds.north_m[ok]
    say(f"features: {', '.join(feats)}" + (f" (+ squares of {', '.join(quadratic)})"
                                           if quadratic else "")
        + f"; {len(y)} samples with all of them, {int(y.sum())} with fish")
    if len(y) < 10 or not 0 < y.sum() < len(y):
        raise ValueError(f"{len(y)} usable samples, {int(y.sum())} with fish: the model needs "
                         "both (check the marks' times against the samples', and "
                         "--label-tolerance-s)")
    model = HabitatClassifier(feats, quadratic=tuple(quadratic)).fit(X, y)
    block, how = block_size_m(e, n, X, seed=seed)
    say(f"spatial blocks for grouped CV: {block:.0f} m ({how})")
    groups = spatial_blocks(e, n, block)
    prevalence = float(y.mean())
    thr = float(threshold) if threshold is not None else min(0.5, 2 * prevalence)
    # Scores that need a threshold (precision, recall, TSS) are at the ROI threshold:
    # p_fish is a probability, and 0.5 means nothing at a few per cent prevalence.
    cv, oof = {}, {}
    for name, g in (("cv_grouped", groups), ("cv_random", None)):
        p_cv, keep, k = cv_predictions(X, y, groups=g, seed=seed, estimator=model)
        values, confusion = classification_metrics(y[keep], p_cv, thr)
        values.update(n_splits=float(k), n_unscored=float(np.isnan(p_cv).sum()))
        cv[name], oof[name] = (values, confusion), (y[keep], p_cv)
    rel = reliability(*oof["cv_grouped"])
    p_sites = model.p_fish(X)
    fitted, _ = classification_metrics(y, p_sites, thr)
    for name in ("cv_grouped", "cv_random"):
        v = cv[name][0]
        say(f"{name}: AUC {v['auc']:.3f}, Brier {v['brier']:.4f}, mean p {v['mean_p']:.4f} "
            f"vs prevalence {v['prevalence']:.4f}, calibration slope "
            f"{v['calibration_slope']:.2f}, folds {v['n_splits']:.0f}, unscored "
            f"{v['n_unscored']:.0f}")

    poly, dock, area_text = _area(area, ds, int(info.get("seed") or 0))
    say(area_text)
    extent = math.hypot(*np.ptp(np.column_stack([e, n]), axis=0))
    cell = cell_m if cell_m > 0 else max(2.0, extent / 100.0)
    grid = maps.probability_grid(model, ds.frame, poly, e, n, X, cell_m=cell,
                                 max_gap_m=max(block, 3 * cell), seed=seed)
    maps.write_geotiff(grid, str(out / "p_fish.tif"))
    n_cells = maps.write_grid_csv(grid, str(out / "p_fish.csv"))
    say(f"probability map: {grid.nx} x {grid.ny} cells of {cell:.1f} m (EPSG:4326), "
        f"{n_cells} with data -> p_fish.tif, p_fish.csv")

    water = WaterMap(poly, MARGIN_M)
    rois = extract_rois(np.column_stack([e, n]), p_sites, thr, k=None, water=water, seed=seed)
    say(f"ROIs: {len(rois)} from sites with p_fish > {thr:.3f}"
        + (" (twice the prevalence)" if threshold is None else ""))
    start = dock if dock is not None else np.array([ds.track_e_m[0], ds.track_n_m[0]])
    description = load_boat(boat or None)
    energy = EnergyModel(hotel_w=description.power.hotel_load_w)
    budget = budget_wh(description.battery.capacity_wh, RESERVE_FRACTION)
    say(f"boat: {description.name} ({boat or 'the shipped description'}), "
        f"{description.battery.capacity_wh:g} Wh less the {RESERVE_FRACTION:.0%} reserve")
    plan = plan_fine_survey(start, start, rois, water, energy, budget, seed=seed) if rois else None
    roi_feats, roi_rings = [], []
    for r in rois:
        ring = maps.circle_lonlat(ds.frame, r.centre_m, r.radius_m)
        roi_rings.append(ring)
        lat, lon = ds.frame.to_geodetic(float(r.centre_m[0]), float(r.centre_m[1]))
        roi_feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
                          "properties": {"roi_id": r.roi_id, "lat_deg": float(lat),
                                         "lon_deg": float(lon), "radius_m": r.radius_m,
                                         "value": r.value, "n_sites": r.n_sites,
                                         "visited": bool(plan and r.roi_id in plan.visited)}})
    maps.write_geojson(roi_feats, str(out / "rois.geojson"), "rois")
    track_ll = maps.line_lonlat(ds.frame, ds.track_e_m, ds.track_n_m)
    plan_ll = maps.line_lonlat(ds.frame, plan.waypoints_m[:, 0], plan.waypoints_m[:, 1]) \
        if plan is not None else []
    tracks = [{"type": "Feature", "geometry": {"type": "LineString", "coordinates": track_ll},
               "properties": {"kind": "survey", "n_fixes": len(track_ll)}}]
    if plan is not None:
        tracks.append({"type": "Feature",
                       "geometry": {"type": "LineString", "coordinates": plan_ll},
                       "properties": {"kind": "stage2_plan", "length_m": plan.length_m,
                                      "energy_wh": plan.energy_wh, "budget_wh": plan.budget_wh,
                                      "visited": plan.visited, "dropped": plan.dropped}})
        say(f"stage-2 plan: {plan.length_m:.0f} m, {plan.energy_wh:.1f} of {plan.budget_wh:.1f} "
            f"Wh, ROIs {plan.visited}, dropped {plan.dropped}")
    maps.write_geojson(tracks, str(out / "track.geojson"), "track")

    _fig_reliability(rel, out / "reliability.png")
    _fig_map(grid, ds, roi_rings, plan_ll, out / "map.png")
    summary = {
        "store": str(store_path), "mission": info.get("name"), "area": area_text,
        "features": feats, "quadratic": list(quadratic), "n_samples": ds.n_samples,
        "n_used": int(len(y)), "n_fish": int(y.sum()), "prevalence": prevalence,
        "implausible": ds.implausible, "implausible_kept": keep_implausible,
        "block_m": block, "block_how": how, "threshold": thr,
        "cv_grouped": cv["cv_grouped"][0], "cv_random": cv["cv_random"][0],
        "fitted": fitted, "reliability": rel,
        "model": {"terms": model.terms_, "coef": model.coef_.tolist(),
                  "intercept": model.intercept_, "prior_shift": model.prior_shift_},
        "grid": {"nx": grid.nx, "ny": grid.ny, "cell_m": cell, "crs": "EPSG:4326",
                 "west_deg": grid.west_deg, "north_deg": grid.north_deg},
        "rois": [f["properties"] for f in roi_feats],
        "plan": None if plan is None else {"length_m": plan.length_m,
                                           "energy_wh": plan.energy_wh,
                                           "visited": plan.visited, "dropped": plan.dropped},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    _write_report(out / "report.html", summary)
    say(f"report: {out / 'report.html'}")
    return summary


def _table(rows, head) -> str:
    e = html.escape
    return ("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
            + "</table>")


def _f(v, fmt=".3f") -> str:
    return "NaN" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _write_report(path: Path, s: dict) -> None:
    e = html.escape
    g, r = s["cv_grouped"], s["cv_random"]
    keys = [("AUC", "auc", ".3f"), ("Brier", "brier", ".4f"),
            (f"TSS at {s['threshold']:.3f}", "tss", ".3f"),
            ("mean p", "mean_p", ".4f"), ("prevalence", "prevalence", ".4f"),
            ("calibration slope", "calibration_slope", ".2f"),
            ("calibration intercept", "calibration_intercept", ".2f"),
            (f"precision at {s['threshold']:.3f}", "precision", ".3f"),
            (f"recall at {s['threshold']:.3f}", "recall", ".3f"), ("folds", "n_splits", ".0f"),
            ("rows unscored", "n_unscored", ".0f"), ("rows", "n", ".0f")]
    cv_rows = [(label, _f(g.get(k), fmt), _f(r.get(k), fmt)) for label, k, fmt in keys]
    impl = [(k, v) for k, v in s["implausible"].items()] or [("none", "")]
    rois = [(p["roi_id"], f"{p['lat_deg']:.6f}", f"{p['lon_deg']:.6f}", f"{p['radius_m']:.1f}",
             f"{p['value']:.3g}", p["n_sites"], "yes" if p["visited"] else "no")
            for p in s["rois"]]
    plan = s["plan"]
    body = [
        f"<h1>Survey analysis: {e(str(s['mission'] or s['store']))}</h1>",
        f"<p>{e(s['area'])}</p>",
        "<h2>Data</h2>",
        _table([("water samples", s["n_samples"]),
                ("used (position and every feature)", s["n_used"]),
                ("with fish", s["n_fish"]), ("prevalence", f"{s['prevalence']:.4f}"),
                ("features", ", ".join(s["features"]) + (
                    f" + squares of {', '.join(s['quadratic'])}" if s["quadratic"] else ""))],
               ("", "")),
        "<h3>Implausible values (" + ("kept in the fit" if s["implausible_kept"]
                                       else "left out of the fit") + ")</h3>",
        _table(impl, ("variable and bound", "values")),
        "<h2>Validation</h2>",
        f"<p>Grouped CV: spatial blocks of {s['block_m']:.0f} m ({e(s['block_how'])}), "
        "stratified so that every training fold holds fish. p_fish is calibrated to the "
        "observed prevalence (prior correction), so a threshold is a probability.</p>",
        _table(cv_rows, ("metric", "grouped CV", "random CV")),
        '<p><img src="reliability.png" alt="reliability diagram"></p>',
        "<h2>Probability map, ROIs and stage-2 plan</h2>",
        f"<p>Map: {s['grid']['nx']} x {s['grid']['ny']} cells of {s['grid']['cell_m']:.1f} m in "
        "EPSG:4326 (p_fish.tif: band 1 p_fish, band 2 its sd; p_fish.csv). ROIs from sites with "
        f"p_fish above {s['threshold']:.3f}.</p>",
        '<p><img src="map.png" alt="probability map"></p>',
        _table(rois, ("ROI", "lat", "lon", "radius m", "value", "sites", "in plan"))
        if rois else "<p>no ROI: no site above the threshold</p>",
        (f"<p>Stage-2 plan: {plan['length_m']:.0f} m, {plan['energy_wh']:.1f} Wh, ROIs "
         f"{plan['visited']}, dropped {plan['dropped']} (track.geojson).</p>") if plan
        else "<p>no stage-2 plan</p>",
    ]
    page = ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>Survey analysis</title>"
            "<style>body{font-family:sans-serif;max-width:60em}td,th{padding:2px 8px;"
            "border-bottom:1px solid #ddd}</style></head><body>" + "".join(body) + "</body></html>")
    path.write_text(page, encoding="utf-8")


def analyze_main(args) -> int:
    """The ``oboat analyze`` command (arguments from :mod:`.cli`)."""
    split = lambda s: [x.strip() for x in s.split(",") if x.strip()]  # noqa: E731
    try:
        analyze(args.store, args.out, area=args.area, features=split(args.features),
                quadratic=split(args.quadratic), threshold=args.threshold,
                label_tolerance_s=args.label_tolerance_s,
                keep_implausible=args.keep_implausible, cell_m=args.cell_m, seed=args.seed,
                boat=args.boat)
    except (FileNotFoundError, ValueError) as exc:  # BoatError is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
