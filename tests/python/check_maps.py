"""Checks analysis/maps.py and analysis/animate.py on a synthetic run.

Usage: check_maps.py RUN OUT_DIR

RUN is a synthetic-city `movi run` with positions.parquet, dispatches.parquet and
forecast.parquet (`--set output.positions_every_s=60 --set output.dispatches=true --set
output.forecast=true`, a policy that dispatches). Checks:
1. maps of RUN: every map is a valid, non-trivial PNG (tests/python/check_figures.py's
   test, plus more than a few colours);
2. known rejects: a copy of RUN whose requests are rejected exactly when their pickup lies
   in one dispatch region: zone_stats.csv gives that region reject rate 1 and every other
   0, and the darkest red of the map is drawn, where that region lies, and nowhere else;
3. the difference map of RUN and the copy is written;
3b. supply against forecast demand: RUN's supply_demand_h08.csv takes its demand from the
   forecast and equals, summed, the mean over the 8 o'clock updates of Σ forecast per hour
   computed here from forecast.parquet; a copy whose forecast lies all in one region gets
   demand there only; the copy without forecast.parquet falls back to the requests made
   with a note naming output.forecast;
4. animate.py writes a GIF of the first hour: one frame per minute, not one colour; and an
   MP4 of the first half hour that decodes (imageio-ffmpeg) to the same frame count, with
   frames that change;
5. a run without positions: animate.py and viewer/build.py name output.positions_every_s.
Exits non-zero naming each failure.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "analysis"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_figures import problem  # noqa: E402
from rundata import load_run, zones_for  # noqa: E402

failures: list[str] = []


def check(ok: bool, what: str) -> None:
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def py(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True)


def png_ok(path: Path) -> None:
    p = problem(path)
    check(p is None, f"{path.name}: {p or 'valid PNG'}")
    if p is None:
        colours = Image.open(path).convert("RGB").getcolors(1 << 20) or []
        check(len(colours) > 10, f"{path.name}: {len(colours)} colours (not blank)")


def main(argv: list[str]) -> int:
    run_dir, out = Path(argv[0]), Path(argv[1])
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    r = py(str(ROOT / "analysis/maps.py"), str(run_dir), "--out", str(out / "maps"))
    check(r.returncode == 0, f"maps.py RUN: {r.stderr.strip()[-300:]}")
    for name in ("reject_wait.png", "supply_demand_h08.png", "dispatch_flows.png"):
        png_ok(out / "maps" / name)

    # 2. Known rejects: all in one region.
    hot_dir = out / "hot-run"
    hot_dir.mkdir()
    for f in ("manifest.json", "summary.parquet", "positions.parquet"):
        shutil.copy(run_dir / f, hot_dir / f)
    run = load_run(run_dir)
    zones = zones_for(run)
    req = run.requests()
    zid = zones.assign(req["origin_lon"].to_numpy(), req["origin_lat"].to_numpy())
    vals, cnts = np.unique(zid[zid > 0], return_counts=True)
    hot = int(vals[np.argsort(-cnts, kind="stable")[2]])  # the third busiest region
    rejected = zid == hot
    req = req.with_columns(
        pl.Series("status", ["rejected" if x else "accepted" for x in rejected]),
        pl.when(pl.Series(rejected)).then(None).otherwise(pl.col("wait_s")).alias("wait_s"))
    req.write_parquet(hot_dir / "requests.parquet")
    r = py(str(ROOT / "analysis/maps.py"), str(run_dir), str(hot_dir), "--out", str(out / "hot"))
    check(r.returncode == 0, f"maps.py RUN HOT: {r.stderr.strip()[-300:]}")
    r = py(str(ROOT / "analysis/maps.py"), str(hot_dir), "--out", str(out / "hot-only"))
    check(r.returncode == 0, f"maps.py HOT: {r.stderr.strip()[-300:]}")
    stats = pl.read_csv(out / "hot-only" / "zone_stats.csv").filter(pl.col("reject_rate").is_not_null())
    rates = dict(zip(stats["zone"].to_list(), stats["reject_rate"].to_list()))
    check(rates.get(hot) == 1.0, f"region {hot - 1} (all rejects) has reject rate 1: {rates.get(hot)}")
    others = [v for z, v in rates.items() if z != hot]
    check(len(others) > 3 and max(others) == 0.0, f"the {len(others)} other coloured regions have rate 0")
    colour = stats.filter(pl.col("zone") == hot)["reject_colour"][0]
    rgb = tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))
    img = Image.open(out / "hot-only" / "reject_wait.png").convert("RGB")
    w, h = img.size
    left = img.crop((0, 0, w // 2, h))  # the reject-rate panel
    pixels = sum(c for c, px in (left.getcolors(1 << 20) or []) if px == rgb)
    check(pixels > 50, f"the hot region's colour {colour} fills {pixels} pixels of the reject map")
    cold = stats.filter(pl.col("zone") != hot)["reject_colour"].unique().to_list()
    check(colour not in cold, f"no other region is drawn in {colour}")
    png_ok(out / "hot" / "diff_reject_wait.png")

    # 3b. Supply against forecast demand.
    sd = pl.read_csv(out / "maps" / "supply_demand_h08.csv")
    check(sd["demand_from"].unique().to_list() == ["forecast"], f"RUN's demand is the forecast: {sd['demand_from'].unique().to_list()}")
    fc = pl.read_parquet(run_dir / "forecast.parquet").filter(pl.col("time").dt.hour() == 8)
    per_update = fc.group_by("time_s").agg((pl.col("forecast") * 3600 / pl.col("horizon_s")).sum())
    expected = float(per_update["forecast"].sum()) / max(fc["time_s"].n_unique(), 1)
    got = float(sd["demand_per_hour"].sum())
    check(expected > 0 and abs(got - expected) <= 1e-6 * expected + 1e-9,
          f"forecast demand at 8:00 sums to {got:.3f}/h, forecast.parquet says {expected:.3f}/h")
    hot_fc = out / "hot-forecast"
    shutil.copytree(hot_dir, hot_fc)
    fz = zones.assign(fc["lon"].to_numpy(), fc["lat"].to_numpy())
    fc.with_columns(pl.when(pl.Series(fz == hot)).then(pl.col("forecast")).otherwise(0.0).alias("forecast")) \
        .write_parquet(hot_fc / "forecast.parquet")
    r = py(str(ROOT / "analysis/maps.py"), str(hot_fc), "--hours", "8", "--out", str(out / "hot-forecast-maps"))
    check(r.returncode == 0, f"maps.py HOT-FORECAST: {r.stderr.strip()[-300:]}")
    sd = pl.read_csv(out / "hot-forecast-maps" / "supply_demand_h08.csv")
    with_demand = sd.filter(pl.col("demand_per_hour") > 0)["zone"].to_list()
    check(with_demand == [hot], f"forecast all in region {hot - 1}: demand drawn in {with_demand}")
    sd = pl.read_csv(out / "hot-only" / "supply_demand_h08.csv")
    r = py(str(ROOT / "analysis/maps.py"), str(hot_dir), "--hours", "8", "--out", str(out / "hot-only"))
    check(sd["demand_from"].unique().to_list() == ["requests made"] and "output.forecast" in r.stdout,
          f"without forecast.parquet: the requests made, with a note: {r.stdout.strip()[:200]}")

    # 4. Animation of the first hour.
    gif = out / "first-hour.gif"
    r = py(str(ROOT / "analysis/animate.py"), str(run_dir), "--out", str(gif), "--to", "1")
    check(r.returncode == 0, f"animate.py: {(r.stdout + r.stderr).strip()[-300:]}")
    if gif.is_file():
        im = Image.open(gif)
        check(im.format == "GIF" and im.n_frames >= 59, f"GIF with {im.n_frames} frames (one a minute)")
        check(gif.stat().st_size > 20_000, f"GIF of {gif.stat().st_size} bytes")
        im.seek(im.n_frames - 1)
        check(len(im.convert("RGB").getcolors(1 << 20) or []) > 4, "last frame not one colour")

    # 4b. The same as MP4, decoded back with imageio-ffmpeg's reader.
    mp4 = out / "first-half-hour.mp4"
    r = py(str(ROOT / "analysis/animate.py"), str(run_dir), "--out", str(mp4), "--to", "0.5")
    check(r.returncode == 0, f"animate.py mp4: {(r.stdout + r.stderr).strip()[-300:]}")
    if mp4.is_file():
        import imageio_ffmpeg
        head = mp4.read_bytes()[:12]
        check(head[4:8] == b"ftyp", f"MP4 starts with an ftyp box: {head!r}")
        reader = imageio_ffmpeg.read_frames(str(mp4))
        meta = next(reader)
        w, h = meta["size"]
        frames = [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3) for f in reader]
        check(len(frames) >= 29, f"MP4 with {len(frames)} frames (one a minute over 30 minutes)")
        check(w >= 200 and h >= 200, f"MP4 of {w}x{h}")
        if len(frames) >= 2:
            changed = np.abs(frames[0].astype(int) - frames[-1].astype(int)).max(axis=2) > 40
            check(changed.sum() > 20, f"first and last MP4 frames differ in {changed.sum()} pixels")
            check(frames[-1].std() > 5, "last MP4 frame not one colour")

    # 5. No positions.
    bare = out / "bare-run"
    shutil.copytree(hot_dir, bare)
    (bare / "positions.parquet").unlink()
    r = py(str(ROOT / "analysis/animate.py"), str(bare), "--out", str(out / "x.gif"))
    check(r.returncode != 0 and "output.positions_every_s" in r.stderr,
          f"animate.py without positions names the option: {r.stderr.strip()}")
    r = py(str(ROOT / "analysis/viewer/build.py"), str(bare), "--out", str(out / "bare.html"))
    check(r.returncode == 0 and "output.positions_every_s" in r.stdout,
          f"viewer without positions names the option: {r.stdout.strip()}")
    # A run given zones of another city: an error naming both.
    fake = out / "fake-zones.geojson"
    fake.write_text(json.dumps({"type": "FeatureCollection", "features": [{
        "type": "Feature", "properties": {"LocationID": 1, "zone": "Nowhere"},
        "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]]}}]}))
    r = py(str(ROOT / "analysis/maps.py"), str(run_dir), "--zones", str(fake), "--out", str(out / "bad"))
    check(r.returncode != 0 and str(fake) in r.stderr and "synthetic" in r.stderr,
          f"zones of another scenario: {r.stderr.strip()}")
    if failures:
        print(f"check_maps: {len(failures)} failure(s)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
