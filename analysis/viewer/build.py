#!/usr/bin/env python3
"""Writes one self-contained HTML page showing a movi run (no network needed to open it).

Usage:
    python3 analysis/viewer/build.py RUN --out FILE.html [--zones taxi_zones.geojson]
        [--max-points 2000000] [--max-requests 300000]

The page inlines analysis/viewer/dist/viewer.js (built from src/ by `npm ci && npm run
build` in analysis/viewer; the built file is committed, so building a page needs only
Python) and the run's data as JSON: the zones (simplified outlines, with reject rate, mean
wait and requests by pickup zone for the choropleth layers; with forecast.parquet
(`output.forecast`) also the policy's forecast, the idle vehicles and their difference per
zone at every forecast update, shown at the update before each frame), the summary metrics, the
requests (time, pickup, rejected) and, when the run wrote positions.parquet
(`output.positions_every_s`), every sampled vehicle position as 16-bit offsets (~1 m) from
the map's corner, base64. A run without positions gets a page of zones and requests and a
printed hint naming `output.positions_every_s`. More than --max-points vehicle positions
(vehicles × frames) are thinned — frames first (every k-th minute), then vehicles — with a
printed note, so the page stays small enough for a browser (~3 bytes a point after base64).
"""

from __future__ import annotations

import argparse
import base64
import calendar
import html
import json
import math
import sys
from pathlib import Path

import numpy as np
import polars as pl

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from rundata import RunDataError, load_run, zones_for  # noqa: E402
from maps import zone_stats  # noqa: E402

SUMMARY_KEYS = ["scenario", "policy", "seed", "fleet_size", "lambda", "horizon", "requests",
                "accepted", "rejected", "reject_rate", "mean_wait_s",
                "idle_cruising_s_per_accepted", "utilisation_mean", "dispatches"]


def b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode()


def simplify(ring: np.ndarray, step: float) -> list[float]:
    """Drops vertices closer than `step` degrees to the last kept one (outlines only)."""
    kept = [ring[0]]
    for p in ring[1:]:
        if abs(p[0] - kept[-1][0]) + abs(p[1] - kept[-1][1]) >= step:
            kept.append(p)
    return [round(float(v), 5) for p in kept for v in p]


def build(run_dir: str, out: Path, zones_path: str | None, max_points: int, max_requests: int) -> None:
    run = load_run(run_dir)
    zones = zones_for(run, zones_path)
    lon0, lon1, lat0, lat1 = zones.bounds()
    quantum = 1e-5  # degrees per unit: ~1 m, and 16 bits cover ±0.33° (a city)
    if max(lon1 - lon0, lat1 - lat0) / quantum > 32767:
        quantum = max(lon1 - lon0, lat1 - lat0) / 32000
    stats = zone_stats(run, zones, 5)
    span = max(lon1 - lon0, lat1 - lat0)
    zone_rows = []
    for z, rq, rr, w in stats.select("zone", "requests", "reject_rate", "mean_wait_s").iter_rows():
        if zones.focus and z not in zones.focus:
            continue
        zone_rows.append({
            "id": z, "name": zones.names[z], "requests": rq, "reject_rate": rr,
            "mean_wait_min": None if w is None else round(w / 60, 2),
            "rings": [simplify(r, span / 2000) for r in zones.rings[z]],
        })

    def qx(lon):
        return np.clip(np.round((np.asarray(lon) - lon0) / quantum), -32768, 32767).astype(np.int16)

    def qy(lat):
        return np.clip(np.round((np.asarray(lat) - lat0) / quantum), -32768, 32767).astype(np.int16)

    notes = []
    req = run.requests().select("request_s", "origin_lon", "origin_lat", "status", "in_window").sort("request_s")
    if len(req) > max_requests:
        k = math.ceil(len(req) / max_requests)
        notes.append(f"requests thinned: every {k}th of {len(req)} drawn (the running reject rate too)")
        req = req.gather_every(k)
    data = {
        "title": run.label,
        "start_ms": calendar.timegm(run.summary["start"].timetuple()) * 1000,
        "bounds": [lon0, lon1, lat0, lat1],
        "quantum": quantum,
        "zones": zone_rows,
        "zone_kind": zones.kind,
        "summary": {k: run.summary.get(k) for k in SUMMARY_KEYS},
        "requests": {
            "t": req["request_s"].to_list(),
            "x": qx(req["origin_lon"].to_numpy()).tolist(),
            "y": qy(req["origin_lat"].to_numpy()).tolist(),
            "rejected": (req["status"] == "rejected").cast(pl.UInt8).to_list(),
            "w": req["in_window"].cast(pl.UInt8).to_list(),
        },
    }
    ppath = run.dir / "positions.parquet"
    if ppath.is_file():
        pos = pl.read_parquet(ppath).sort("time_s", "vehicle_id")
        times = np.unique(pos["time_s"].to_numpy())
        vehicles = np.unique(pos["vehicle_id"].to_numpy())
        every_s = int(times[1] - times[0]) if len(times) > 1 else 60
        k_t = max(1, math.ceil(len(pos) / max_points))
        if k_t > 1:
            times = times[::k_t]
            pos = pos.filter(pl.col("time_s").is_in(times.tolist()))
            every_s *= k_t
        k_v = max(1, math.ceil(len(pos) / max_points))
        if k_v > 1:
            vehicles = vehicles[::k_v]
            pos = pos.filter(pl.col("vehicle_id").is_in(vehicles.tolist()))
        if k_t > 1 or k_v > 1:
            notes.append(f"positions thinned to at most {max_points} points: every {k_t}th frame"
                         f" ({every_s} s apart), every {k_v}th vehicle ({len(vehicles)} drawn)")
        states = pos["state"].replace_strict(
            {"idle": 0, "dispatched": 1, "en_route": 2, "occupied": 3}, return_dtype=pl.UInt8)
        t_col = pos["time_s"].to_numpy()
        offsets = np.searchsorted(t_col, times).tolist() + [len(pos)]
        data["times"] = times.tolist()
        data["every_s"] = every_s
        data["positions"] = {
            "x": b64(qx(pos["lon"].to_numpy())), "y": b64(qy(pos["lat"].to_numpy())),
            "state": b64(states.to_numpy()), "offsets": offsets,
        }
    else:
        notes.append(f"{ppath} missing: no vehicles drawn; rerun with"
                     " `--set output.positions_every_s=60` to see them")
        data["times"] = list(range(0, run.summary["duration_min"] * 60 + 1, 600))
        data["every_s"] = 600
    data["forecast"] = forecast_layers(run, zones, {r["id"] for r in zone_rows})
    if data["forecast"] is None:
        notes.append(f"{run.dir / 'forecast.parquet'} missing: no forecast layers; rerun with"
                     " `--set output.forecast=true` to see the policy's demand forecast")
    data["notes"] = notes
    for n in notes:
        print(f"viewer: note: {n}")
    bundle = (HERE / "dist" / "viewer.js").read_text()
    template = (HERE / "template.html").read_text()
    summary_rows = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(fmt(v))}</td></tr>"
        for k, v in data["summary"].items())
    page = (template.replace("{{TITLE}}", html.escape(run.label))
            .replace("{{SUMMARY}}", summary_rows)
            .replace("{{NOTES}}", html.escape(" · ".join(notes)))
            .replace("{{DATA}}", json.dumps(data, separators=(",", ":")).replace("</", "<\\/"))
            .replace("{{BUNDLE}}", bundle.replace("</script", "<\\/script")))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    print(f"viewer: {out} ({out.stat().st_size / 1e6:.1f} MB, {len(data['times'])} frames)")


def forecast_layers(run, zones, shown: set[int]) -> dict | None:
    """The time-varying zone layers from forecast.parquet (None without it): at each
    forecast update, per zone, the forecast in requests per hour and the idle vehicles, and
    their difference (idle − forecast). The page shows the latest update at or before the
    frame's time."""
    path = run.dir / "forecast.parquet"
    if not path.is_file():
        return None
    fc = pl.read_parquet(path, columns=["time_s", "lon", "lat", "forecast", "horizon_s", "idle"])
    z = zones.assign(fc["lon"].to_numpy(), fc["lat"].to_numpy())
    ids = np.array(sorted(shown), dtype=np.int64)
    times = np.unique(fc["time_s"].to_numpy())
    row = np.searchsorted(times, fc["time_s"].to_numpy())
    keep = np.isin(z, ids)
    zc = np.searchsorted(ids, z)  # the column of each kept row's zone
    rate = np.zeros((len(times), len(ids)))
    idle = np.zeros((len(times), len(ids)))
    per_hour = fc["forecast"].to_numpy() * 3600.0 / fc["horizon_s"].to_numpy()
    np.add.at(rate, (row[keep], zc[keep]), per_hour[keep])
    np.add.at(idle, (row[keep], zc[keep]), fc["idle"].to_numpy()[keep])
    return {
        "times": times.tolist(), "zones": ids.tolist(),
        "rate": np.round(rate, 2).tolist(), "idle": idle.astype(int).tolist(),
    }


def fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run")
    p.add_argument("--out", required=True)
    p.add_argument("--zones")
    p.add_argument("--max-points", type=int, default=2_000_000)
    p.add_argument("--max-requests", type=int, default=300_000)
    args = p.parse_args(argv)
    try:
        build(args.run, Path(args.out), args.zones, args.max_points, args.max_requests)
    except RunDataError as e:
        print(f"viewer: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
