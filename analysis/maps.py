#!/usr/bin/env python3
"""Maps of one movi run, or of the difference of two (Polars + matplotlib, headless).

Usage:
    python3 analysis/maps.py RUN [RUN2] --out DIR [--zones taxi_zones.geojson]
        [--hours 8,18] [--min-requests 5] [--flows 60]

Areas ("zones") are the taxi zones of a prepared NYC scenario or the dispatch regions of
the synthetic city (see analysis/rundata.py). Requests count in the zone of their pickup,
over the measured window (`in_window`). Zones with fewer than --min-requests requests are
left white (hatched) rather than coloured by noise. Maps written (each skipped, with the
reason printed, when its data are missing):
1. reject_wait.png: reject rate and mean wait by pickup zone (choropleths; the busiest
   zones are labelled `rejected/requests`).
2. supply_demand_hHH.png for each --hours HH: mean idle vehicles per zone over that clock
   hour (positions.parquet, else forecast.parquet's update instants) against the demand the
   policy forecast for it (forecast.parquet, `output.forecast`: requests per hour, the mean
   of the hour's updates) or, in a run without it, the requests made in it; and their
   difference (idle − demand, diverging): the imbalance dispatch should fix. The numbers
   per zone go to supply_demand_hHH.csv (zone, idle, demand_per_hour and their sources).
3. dispatch_flows.png: dispatch orders between zones (dispatches.parquet) as arrows from
   centroid to centroid, width by count (the --flows largest flows; orders within one zone
   are counted in its colour).
4. With RUN2: diff_reject_wait.png: RUN2 − RUN of reject rate and mean wait per zone on a
   symmetric diverging scale (blue: RUN2 lower).
Every map has the zone outlines (and the synthetic city's streets), a scale bar, a colour
bar and a title naming the run, policy, λ and fleet. The per-zone numbers behind the maps
go to DIR/zone_stats.csv (with the colour each zone was drawn in); the PNGs written are
listed in DIR/figures.txt (tests/python/check_figures.py checks them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402
from matplotlib import colors as mcolors  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rundata import (  # noqa: E402
    Run, RunDataError, Zones, draw_outlines, load_run, scale_bar, zones_for)


def zone_stats(run: Run, zones: Zones, min_requests: int) -> pl.DataFrame:
    req = run.requests().filter(pl.col("in_window"))
    zid = zones.assign(req["origin_lon"].to_numpy(), req["origin_lat"].to_numpy())
    req = req.with_columns(pl.Series("zone", zid))
    stats = (
        req.filter(pl.col("zone") > 0)
        .group_by("zone")
        .agg(
            pl.len().alias("requests"),
            (pl.col("status") == "rejected").sum().alias("rejected"),
            pl.col("wait_s").mean().alias("mean_wait_s"),
        )
        .with_columns((pl.col("rejected") / pl.col("requests")).alias("reject_rate"))
    )
    all_zones = pl.DataFrame({"zone": sorted(zones.rings)}, schema={"zone": pl.Int64})
    stats = all_zones.join(stats.with_columns(pl.col("zone").cast(pl.Int64)), on="zone", how="left")
    stats = stats.with_columns(pl.col("requests").fill_null(0), pl.col("rejected").fill_null(0))
    few = pl.col("requests") < min_requests
    return stats.with_columns(
        pl.when(few).then(None).otherwise(pl.col("reject_rate")).alias("reject_rate"),
        pl.when(few).then(None).otherwise(pl.col("mean_wait_s")).alias("mean_wait_s"),
        pl.Series("name", [zones.names[z] for z in stats["zone"]]),
    )


def choropleth(ax, zones: Zones, values: dict[int, float], cmap, norm, label: str,
               counts: dict[int, str] | None = None) -> dict[int, str]:
    """Fills each zone with its value's colour (None: white, hatched); returns the colours."""
    polys, faces, drawn = [], [], {}
    empty = []
    for zid, rings in zones.rings.items():
        v = values.get(zid)
        if v is None or not np.isfinite(v):
            empty.extend(rings)
            continue
        c = cmap(norm(v))
        drawn[zid] = mcolors.to_hex(c)
        for r in rings:
            polys.append(r)
            faces.append(c)
    ax.add_collection(PolyCollection(polys, facecolors=faces, edgecolors="none", zorder=0.5))
    ax.add_collection(PolyCollection(empty, facecolors="white", edgecolors="#cccccc",
                                     hatch="////", linewidths=0, zorder=0.4))
    draw_outlines(ax, zones)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    plt.colorbar(sm, ax=ax, shrink=0.7, label=label)
    for zid, text in (counts or {}).items():
        x, y = zones.centroid(zid)
        ax.text(x, y, text, fontsize=6, ha="center", va="center", zorder=6,
                bbox=dict(boxstyle="round,pad=0.1", fc="white", alpha=0.6, lw=0))
    scale_bar(ax)
    return drawn


def labels_for(stats: pl.DataFrame, n: int = 12) -> dict[int, str]:
    top = stats.filter(pl.col("requests") > 0).sort("requests", descending=True).head(n)
    return {z: f"{rj}/{rq}" for z, rj, rq in top.select("zone", "rejected", "requests").iter_rows()}


def values(stats: pl.DataFrame, col: str) -> dict[int, float]:
    return {z: v for z, v in stats.select("zone", col).iter_rows() if v is not None}


def figure(n: int):
    fig, axes = plt.subplots(1, n, figsize=(6.5 * n, 7.5), squeeze=False)
    return fig, axes[0]


def map_reject_wait(run: Run, zones: Zones, stats: pl.DataFrame, out: Path) -> dict[int, str]:
    fig, (a, b) = figure(2)
    rr = values(stats, "reject_rate")
    drawn = choropleth(a, zones, rr, plt.cm.Reds, mcolors.Normalize(0, max(rr.values(), default=1) or 1),
                       "reject rate", labels_for(stats))
    a.set_title(f"Reject rate by pickup {zones.kind[:-1]}\n(labels: rejected/requests)")
    w = {k: v / 60 for k, v in values(stats, "mean_wait_s").items()}
    choropleth(b, zones, w, plt.cm.viridis, mcolors.Normalize(0, max(w.values(), default=1) or 1),
               "mean wait, min")
    b.set_title(f"Mean wait by pickup {zones.kind[:-1]}")
    fig.suptitle(run.label)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return drawn


def per_zone(z: np.ndarray, divisor: float) -> dict[int, float]:
    """Points per zone id (0, no zone, left out), divided by `divisor`."""
    return {int(k): c / divisor for k, c in zip(*np.unique(z[z > 0], return_counts=True))}


def hour_idle(run: Run, zones: Zones, hour: int) -> tuple[dict[int, float], str] | None:
    """Mean idle vehicles per zone over clock hour `hour`: from positions.parquet (every
    sample), else from forecast.parquet (the forecast updates), else None."""
    try:
        pos = run.positions()
    except RunDataError:
        pos = None
    if pos is not None:
        at = pos.filter(pl.col("time").dt.hour() == hour)
        samples = at["time_s"].n_unique()
        idle = at.filter(pl.col("state") == "idle")
        z = zones.assign(idle["lon"].to_numpy(), idle["lat"].to_numpy())
        source = "positions"
    else:
        try:
            fc = run.forecast()
        except RunDataError:
            return None
        at = fc.filter(pl.col("time").dt.hour() == hour)
        samples = at["time_s"].n_unique()
        z = np.repeat(zones.assign(at["lon"].to_numpy(), at["lat"].to_numpy()), at["idle"].to_numpy())
        source = "forecast updates"
    if samples == 0:
        return {}, source
    return per_zone(z, samples), source


def hour_demand(run: Run, zones: Zones, hour: int) -> tuple[dict[int, float], str]:
    """Demand per zone in requests per hour over clock hour `hour`, and what it is: the
    policy's forecast (forecast.parquet: mean over the hour's updates of each zone's forecast
    over the horizon, scaled to an hour) when the run wrote it, else the requests made."""
    try:
        fc = run.forecast()
    except RunDataError:
        fc = None
    if fc is not None:
        at = fc.filter(pl.col("time").dt.hour() == hour)
        updates = at["time_s"].n_unique()
        if updates == 0:
            return {}, "forecast"
        z = zones.assign(at["lon"].to_numpy(), at["lat"].to_numpy())
        rate = at["forecast"].to_numpy() * 3600.0 / at["horizon_s"].to_numpy()
        keep = z > 0
        sums = np.bincount(z[keep], weights=rate[keep])
        return {int(k): float(sums[k]) / updates for k in np.nonzero(sums)[0]}, "forecast"
    req = run.requests().filter(pl.col("request_time").dt.hour() == hour)
    days = max(req["request_time"].dt.date().n_unique(), 1)
    rz = zones.assign(req["origin_lon"].to_numpy(), req["origin_lat"].to_numpy())
    return per_zone(rz, days), "requests made"


def map_supply_demand(run: Run, zones: Zones, hour: int, out: Path) -> bool:
    idle_src = hour_idle(run, zones, hour)
    if idle_src is None:
        print("maps: supply_demand skipped: neither positions.parquet nor forecast.parquet in "
              f"{run.dir}; run with `--set output.positions_every_s=60` or `--set output.forecast=true`")
        return False
    idle, idle_from = idle_src
    dem, dem_from = hour_demand(run, zones, hour)
    if not idle and not dem:
        print(f"maps: supply_demand_h{hour:02d} skipped: the run has no data at {hour}:00")
        return False
    if dem_from == "requests made":
        print(f"maps: supply_demand_h{hour:02d}: demand is the requests made ({run.dir} has no "
              "forecast.parquet; `--set output.forecast=true` maps the policy's forecast)")
    fig, axes = figure(3)
    top = max(max(idle.values(), default=1), max(dem.values(), default=1))
    choropleth(axes[0], zones, idle, plt.cm.Greens, mcolors.Normalize(0, top), "idle vehicles (mean)")
    axes[0].set_title(f"Idle supply, {hour:02d}:00-{hour:02d}:59\n(mean over the {idle_from})")
    choropleth(axes[1], zones, dem, plt.cm.Oranges, mcolors.Normalize(0, top), "requests per hour")
    what = "forecast (the policy's)" if dem_from == "forecast" else "requests made"
    axes[1].set_title(f"Demand, {what}, {hour:02d}:00-{hour:02d}:59")
    diff = {z: idle.get(z, 0) - dem.get(z, 0) for z in set(idle) | set(dem)}
    ids = sorted(diff)
    pl.DataFrame({
        "zone": ids, "idle": [idle.get(z, 0.0) for z in ids],
        "demand_per_hour": [dem.get(z, 0.0) for z in ids],
        "idle_from": [idle_from] * len(ids), "demand_from": [dem_from] * len(ids),
    }, schema_overrides={"zone": pl.Int64, "idle": pl.Float64, "demand_per_hour": pl.Float64}) \
        .write_csv(out.with_suffix(".csv"))
    m = max((abs(v) for v in diff.values()), default=1) or 1
    choropleth(axes[2], zones, diff, plt.cm.RdBu, mcolors.TwoSlopeNorm(0, -m, m), "idle − requests per hour")
    axes[2].set_title("Imbalance (red: demand exceeds idle supply)")
    fig.suptitle(run.label)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return True


def map_flows(run: Run, zones: Zones, n_flows: int, out: Path) -> bool:
    try:
        d = run.dispatches()
    except RunDataError as e:
        print(f"maps: dispatch_flows skipped: {e}")
        return False
    if d.is_empty():
        print(f"maps: dispatch_flows skipped: {run.dir} has no dispatch orders (policy {run.summary['policy']})")
        return False
    fz = zones.assign(d["from_lon"].to_numpy(), d["from_lat"].to_numpy())
    tz = zones.assign(d["to_lon"].to_numpy(), d["to_lat"].to_numpy())
    flows = pl.DataFrame({"f": fz, "t": tz}).filter((pl.col("f") > 0) & (pl.col("t") > 0))
    within = flows.filter(pl.col("f") == pl.col("t")).group_by("f").len()
    between = flows.filter(pl.col("f") != pl.col("t")).group_by("f", "t").len().sort("len", descending=True)
    fig, axes = figure(1)
    ax = axes[0]
    stay = {z: float(c) for z, c in within.iter_rows()}
    choropleth(ax, zones, stay, plt.cm.Blues, mcolors.Normalize(0, max(stay.values(), default=1)),
               "orders within the zone")
    top = between.head(n_flows)
    wmax = top["len"].max() if len(top) else 1
    for f, t, c in top.iter_rows():
        (x0, y0), (x1, y1) = zones.centroid(f), zones.centroid(t)
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0), zorder=7,
                    arrowprops=dict(arrowstyle="-|>", color="#d62728", alpha=0.75,
                                    lw=0.5 + 4.5 * c / wmax, mutation_scale=8))
    ax.plot([], [], color="#d62728", lw=5, label=f"{wmax} orders")
    ax.plot([], [], color="#d62728", lw=0.5 + 4.5 / wmax * max(wmax // 4, 1), label=f"{max(wmax // 4, 1)} orders")
    ax.legend(loc="upper left", fontsize=8, title="between zones")
    ax.set_title(f"Dispatch flows: {len(d)} orders, the {len(top)} largest of {len(between)} zone pairs")
    fig.suptitle(run.label)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return True


def map_diff(a: Run, b: Run, zones: Zones, sa: pl.DataFrame, sb: pl.DataFrame, out: Path) -> None:
    j = sa.join(sb, on="zone", suffix="_b")
    fig, axes = figure(2)
    for ax, col, scale, unit in ((axes[0], "reject_rate", 1, "reject rate"), (axes[1], "mean_wait_s", 60, "mean wait, min")):
        d = {z: (vb - va) / scale for z, va, vb in j.select("zone", col, f"{col}_b").iter_rows()
             if va is not None and vb is not None}
        m = max((abs(v) for v in d.values()), default=1) or 1
        choropleth(ax, zones, d, plt.cm.RdBu_r, mcolors.TwoSlopeNorm(0, -m, m), f"Δ {unit}")
        ax.set_title(f"{unit}: {b.dir.name} − {a.dir.name}\n(blue: {b.summary['policy']} lower)")
    fig.suptitle(f"{b.label}\nminus {a.label}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="RUN [RUN2]")
    p.add_argument("--out", required=True)
    p.add_argument("--zones", help="taxi_zones.geojson (default: the one the scenario lists)")
    p.add_argument("--hours", default="8,18")
    p.add_argument("--min-requests", type=int, default=5)
    p.add_argument("--flows", type=int, default=60)
    args = p.parse_args(argv)
    if len(args.runs) > 2:
        p.error("at most two runs")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        runs = [load_run(r) for r in args.runs]
        zones = zones_for(runs[0], args.zones)
        if len(runs) == 2:
            m0, m1 = (r.manifest.get("scenario") for r in runs)
            if m0 != m1:
                raise RunDataError(f"{runs[0].dir} is scenario `{m0}` but {runs[1].dir} is `{m1}`: no common zones")
        written = []
        stats = zone_stats(runs[0], zones, args.min_requests)
        colours = map_reject_wait(runs[0], zones, stats, out / "reject_wait.png")
        written.append("reject_wait.png")
        stats.with_columns(pl.Series("reject_colour", [colours.get(z, "") for z in stats["zone"]])) \
            .write_csv(out / "zone_stats.csv")
        for h in (int(x) for x in args.hours.split(",") if x.strip()):
            name = f"supply_demand_h{h:02d}.png"
            if map_supply_demand(runs[0], zones, h, out / name):
                written.append(name)
        if map_flows(runs[0], zones, args.flows, out / "dispatch_flows.png"):
            written.append("dispatch_flows.png")
        if len(runs) == 2:
            stats_b = zone_stats(runs[1], zones, args.min_requests)
            map_diff(runs[0], runs[1], zones, stats, stats_b, out / "diff_reject_wait.png")
            written.append("diff_reject_wait.png")
    except RunDataError as e:
        print(f"maps: {e}", file=sys.stderr)
        return 1
    (out / "figures.txt").write_text("".join(f"{w}\n" for w in written))
    for w in written:
        print(out / w)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
