"""Reading one movi run for the spatial tools (maps.py, animate.py, viewer/build.py).

A run directory holds manifest.json, summary.parquet, requests.parquet and, when asked
for, positions.parquet (`output.positions_every_s`), dispatches.parquet
(`output.dispatches`) and forecast.parquet (`output.forecast`). The areas a map is drawn in ("zones") are:
- on a prepared NYC scenario, the TLC taxi zones: polygons from the taxi_zones.geojson
  the scenario was prepared from (the manifest lists it among its inputs; `--zones`
  overrides it); a point's zone is the polygon containing it;
- on the synthetic city, the dispatch regions: squares of `dispatch.region_cells` × 150 m
  cells anchored at the city's south-west corner (`synthetic.origin_lon/lat`), drawn over
  the city's avenues and streets.
Every failure is a `RunDataError` whose message names the file and what to do.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl
from matplotlib.path import Path as MplPath

EARTH_RADIUS_M = 6_371_008.8
CELL_M = 150.0
STATES = ["idle", "dispatched", "en_route", "occupied"]
STATE_COLOURS = {
    "idle": "#2ca02c",
    "dispatched": "#1f77b4",
    "en_route": "#ff7f0e",
    "occupied": "#9467bd",
}


class RunDataError(Exception):
    """A run or geometry that cannot be used, with a message naming the file."""


@dataclass
class Zones:
    """Areas of a map: id -> name and polygon rings (lists of (lon, lat) arrays)."""

    kind: str  # "taxi zones" or "dispatch regions"
    source: str
    names: dict[int, str]
    rings: dict[int, list[np.ndarray]]
    streets: list[np.ndarray] = field(default_factory=list)
    # For regions: the square grid, so assignment is arithmetic.
    grid: tuple[float, float, float, float, float, int] | None = None
    # Zones the run touches: maps are framed on them (NYC runs cover a part of the city).
    focus: set[int] | None = None

    def bounds(self) -> tuple[float, float, float, float]:
        ids = self.focus if self.focus else self.rings.keys()
        pts = np.concatenate([r for z in ids for r in self.rings[z]])
        return pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max()

    def centroid(self, zid: int) -> tuple[float, float]:
        ring = max(self.rings[zid], key=len)
        return float(ring[:, 0].mean()), float(ring[:, 1].mean())

    def assign(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """Zone id of each point (0 where none)."""
        lon = np.asarray(lon, dtype=float)
        lat = np.asarray(lat, dtype=float)
        out = np.zeros(len(lon), dtype=np.int64)
        if self.grid is not None:
            lon0, lat0, kx, ky, side, ncols = self.grid
            gx = np.floor(((lon - lon0) * kx + CELL_M / 2) / side).astype(np.int64)
            gy = np.floor(((lat - lat0) * ky + CELL_M / 2) / side).astype(np.int64)
            ids = gy * ncols + gx + 1
            valid = np.isin(ids, list(self.rings)) & (gx >= 0) & (gx < ncols)
            out[valid] = ids[valid]
            return out
        pts = np.column_stack([lon, lat])
        for zid, rings in self.rings.items():
            todo = out == 0
            if not todo.any():
                break
            for ring in rings:
                lo, hi = ring.min(axis=0), ring.max(axis=0)
                box = todo & (pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0])
                box &= (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1])
                if box.any():
                    inside = MplPath(ring).contains_points(pts[box])
                    idx = np.flatnonzero(box)[inside]
                    out[idx] = zid
        return out


@dataclass
class Run:
    dir: Path
    manifest: dict
    summary: dict

    @property
    def label(self) -> str:
        s = self.summary
        lam = s.get("lambda")
        lam_s = f", λ={lam:g}" if lam is not None else ""
        return f"{self.dir.name} ({s['policy']}{lam_s}, {s['fleet_size']} vehicles, seed {s['seed']})"

    def table(self, name: str, option: str | None = None) -> pl.DataFrame:
        path = self.dir / name
        if not path.is_file():
            hint = f"; run with `--set {option}`" if option else ""
            raise RunDataError(f"{path}: missing{hint}")
        return pl.read_parquet(path)

    def requests(self) -> pl.DataFrame:
        return self.table("requests.parquet", "output.requests=true")

    def positions(self) -> pl.DataFrame:
        return self.table("positions.parquet", "output.positions_every_s=60")

    def dispatches(self) -> pl.DataFrame:
        return self.table("dispatches.parquet", "output.dispatches=true")

    def forecast(self) -> pl.DataFrame:
        return self.table("forecast.parquet", "output.forecast=true")


def load_run(path: str | Path) -> Run:
    d = Path(path)
    mpath = d / "manifest.json"
    if not mpath.is_file():
        raise RunDataError(f"{mpath}: missing (not a `movi run --out` directory)")
    manifest = json.loads(mpath.read_text())
    if not manifest.get("complete"):
        raise RunDataError(f"{mpath}: the run is not complete")
    spath = d / "summary.parquet"
    if not spath.is_file():
        raise RunDataError(f"{spath}: missing")
    summary = pl.read_parquet(spath).row(0, named=True)
    return Run(d, manifest, summary)


def _geojson_rings(geom: dict) -> list[np.ndarray]:
    if geom["type"] == "Polygon":
        polys = [geom["coordinates"]]
    elif geom["type"] == "MultiPolygon":
        polys = geom["coordinates"]
    else:
        return []
    return [np.asarray(p[0], dtype=float)[:, :2] for p in polys]


def taxi_zones(path: Path) -> Zones:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RunDataError(f"{path}: not a readable GeoJSON file ({e})") from e
    names: dict[int, str] = {}
    rings: dict[int, list[np.ndarray]] = {}
    for f in doc.get("features", []):
        p = f.get("properties") or {}
        zid = p.get("LocationID", p.get("location_id", p.get("OBJECTID")))
        if zid is None or not f.get("geometry"):
            continue
        zid = int(zid)
        names[zid] = str(p.get("zone", zid))
        rings.setdefault(zid, []).extend(_geojson_rings(f["geometry"]))
    if not rings:
        raise RunDataError(f"{path}: no taxi-zone polygons (features with LocationID)")
    return Zones("taxi zones", str(path), names, rings)


def synthetic_regions(run: Run) -> Zones:
    cfg = run.manifest["config"]
    syn = cfg["synthetic"]
    lon0, lat0 = syn["origin_lon"], syn["origin_lat"]
    k = EARTH_RADIUS_M * math.pi / 180.0
    kx, ky = k * math.cos(math.radians(lat0)), k
    width = (syn["avenues"] - 1) * syn["avenue_spacing_m"]
    height = (syn["streets"] - 1) * syn["street_spacing_m"]
    side = cfg["dispatch"]["region_cells"] * CELL_M
    ncols = int(math.ceil((width + CELL_M) / side))
    nrows = int(math.ceil((height + CELL_M) / side))

    def ll(x: float, y: float) -> tuple[float, float]:
        return lon0 + x / kx, lat0 + y / ky

    rings, names = {}, {}
    for r in range(nrows):
        for c in range(ncols):
            x0, y0 = c * side - CELL_M / 2, r * side - CELL_M / 2
            x1, y1 = x0 + side, y0 + side
            zid = r * ncols + c + 1
            rings[zid] = [np.array([ll(x0, y0), ll(x1, y0), ll(x1, y1), ll(x0, y1), ll(x0, y0)])]
            names[zid] = f"region {zid - 1}"
    streets = [np.array([ll(i * syn["avenue_spacing_m"], 0), ll(i * syn["avenue_spacing_m"], height)])
               for i in range(syn["avenues"])]
    streets += [np.array([ll(0, j * syn["street_spacing_m"]), ll(width, j * syn["street_spacing_m"])])
                for j in range(0, syn["streets"], 5)]
    return Zones("dispatch regions", "synthetic city", names, rings, streets,
                 grid=(lon0, lat0, kx, ky, side, ncols))


def zones_for(run: Run, zones_path: str | None = None) -> Zones:
    """The run's map areas (see the module doc); checks that the run lies in them."""
    if zones_path is None and run.manifest.get("scenario") == "synthetic":
        return synthetic_regions(run)
    if zones_path is None:
        for inp in run.manifest.get("inputs", []):
            name = inp.get("name", "")
            if name.endswith(".geojson") and "zone" in Path(name).name:
                for base in (Path.cwd(), run.dir, run.dir.parent):
                    if (base / name).is_file():
                        zones_path = str(base / name)
                        break
        if zones_path is None:
            raise RunDataError(
                f"{run.dir}: scenario `{run.manifest.get('scenario')}` lists no readable taxi-zone"
                " GeoJSON among its inputs; pass --zones PATH/taxi_zones.geojson")
    zones = taxi_zones(Path(zones_path))
    req = run.requests()
    sample = req.head(2000)
    hit = (zones.assign(sample["origin_lon"].to_numpy(), sample["origin_lat"].to_numpy()) > 0).mean()
    zones.focus = {int(z) for z in np.unique(zones.assign(req["origin_lon"].to_numpy(), req["origin_lat"].to_numpy())) if z > 0}
    if len(sample) and hit < 0.5:
        raise RunDataError(
            f"run {run.dir} (scenario `{run.manifest.get('scenario')}`) does not lie in the zones of"
            f" {zones_path}: only {hit:.0%} of its pickups fall in a zone")
    return zones


def draw_outlines(ax, zones: Zones, lw: float = 0.3) -> None:
    from matplotlib.collections import LineCollection

    if zones.streets:
        ax.add_collection(LineCollection(zones.streets, colors="#dddddd", linewidths=0.4, zorder=0))
    rings = [r for rs in zones.rings.values() for r in rs]
    ax.add_collection(LineCollection(rings, colors="#888888", linewidths=lw, zorder=1))
    lon0, lon1, lat0, lat1 = zones.bounds()
    ax.set_xlim(lon0, lon1)
    ax.set_ylim(lat0, lat1)
    ax.set_aspect(1 / math.cos(math.radians((lat0 + lat1) / 2)))
    ax.set_xticks([])
    ax.set_yticks([])


def scale_bar(ax, km: float | None = None) -> None:
    lon0, lon1 = ax.get_xlim()
    lat0, lat1 = ax.get_ylim()
    kx = EARTH_RADIUS_M * math.pi / 180 * math.cos(math.radians((lat0 + lat1) / 2))
    span_km = (lon1 - lon0) * kx / 1000
    if km is None:
        km = next(k for k in (20, 10, 5, 2, 1, 0.5, 0.2) if k <= span_km / 4) if span_km > 0.8 else 0.1
    x0 = lon0 + 0.05 * (lon1 - lon0)
    y0 = lat0 + 0.04 * (lat1 - lat0)
    ax.plot([x0, x0 + km * 1000 / kx], [y0, y0], color="black", lw=2.5, zorder=5)
    ax.text(x0, y0 + 0.012 * (lat1 - lat0), f"{km:g} km", fontsize=8, zorder=5)
