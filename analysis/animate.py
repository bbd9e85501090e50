#!/usr/bin/env python3
"""An animation of one movi run's day (matplotlib; GIF by Pillow, MP4 by ffmpeg).

Usage:
    python3 analysis/animate.py RUN --out day.gif|day.mp4 [--every 1] [--from H] [--to H]
        [--zones taxi_zones.geojson] [--fps 12] [--dpi 80]

One frame per --every simulated minutes (default 1) of positions.parquet, which the run
must have written (`--set output.positions_every_s=60`; a run without it is refused with
that hint). Each frame shows every sampled vehicle coloured by state (idle, dispatched,
en route, occupied) over the zone outlines, the requests made since the previous frame
(grey dots; rejected ones as red crosses), the clock, the fleet's state counts and the
running reject rate over the measured window so far. `--from/--to` (hours since the run's
start) cut a part of the day. `.gif` is written with Pillow (matplotlib's PillowWriter);
`.mp4` is encoded by ffmpeg (H.264, yuv420p): the one on PATH, else the binary the PyPI
package imageio-ffmpeg ships (in analysis/requirements.txt); an error says so when neither
is there.
"""

from __future__ import annotations

import argparse
import datetime
import shutil
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import polars as pl  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rundata import (  # noqa: E402
    STATE_COLOURS, STATES, RunDataError, draw_outlines, load_run, scale_bar, zones_for)


def find_ffmpeg() -> str | None:
    """ffmpeg on PATH, else imageio-ffmpeg's bundled binary, else None."""
    found = shutil.which("ffmpeg")
    if found:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:
        return None


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run")
    p.add_argument("--out", required=True)
    p.add_argument("--every", type=int, default=1, help="simulated minutes per frame")
    p.add_argument("--from", dest="t_from", type=float, default=0.0, help="hours since the start")
    p.add_argument("--to", dest="t_to", type=float, default=None, help="hours since the start")
    p.add_argument("--zones")
    p.add_argument("--fps", type=int, default=12)
    p.add_argument("--dpi", type=int, default=80)
    args = p.parse_args(argv)
    out = Path(args.out)
    if out.suffix not in (".gif", ".mp4"):
        p.error("--out must end in .gif or .mp4")
    ffmpeg = find_ffmpeg() if out.suffix == ".mp4" else None
    if out.suffix == ".mp4" and ffmpeg is None:
        print("animate: .mp4 needs ffmpeg (not on PATH, and the imageio-ffmpeg package is not"
              " installed: `pip install imageio-ffmpeg`); or write a .gif instead", file=sys.stderr)
        return 1
    started = time.perf_counter()
    try:
        run = load_run(args.run)
        if not (run.dir / "positions.parquet").is_file():
            raise RunDataError(
                f"{run.dir} has no positions.parquet: rerun it with `--set output.positions_every_s=60`"
                " (positions every 60 s) to animate it")
        zones = zones_for(run, args.zones)
        pos = run.positions().sort("time_s", "vehicle_id")
        req = run.requests().select("request_s", "origin_lon", "origin_lat", "status", "in_window") \
            .sort("request_s")
    except RunDataError as e:
        print(f"animate: {e}", file=sys.stderr)
        return 1
    t_all = pos["time_s"].to_numpy()
    times = np.unique(t_all)
    lo_s, hi_s = args.t_from * 3600, (args.t_to * 3600 if args.t_to is not None else np.inf)
    every_s = args.every * 60
    times = times[(times >= lo_s) & (times <= hi_s)]
    times = times[(times - times[0]) % every_s == 0] if len(times) else times
    if len(times) == 0:
        print(f"animate: no positions between {args.t_from} h and {args.t_to} h", file=sys.stderr)
        return 1
    lon, lat = pos["lon"].to_numpy(), pos["lat"].to_numpy()
    state_idx = pos["state"].replace_strict({s: i for i, s in enumerate(STATES)}, return_dtype=pl.Int8).to_numpy()
    palette = np.array([matplotlib.colors.to_rgba(STATE_COLOURS[s]) for s in STATES])
    r_t = req["request_s"].to_numpy()
    r_lon, r_lat = req["origin_lon"].to_numpy(), req["origin_lat"].to_numpy()
    r_rej = (req["status"] == "rejected").to_numpy()
    r_win = req["in_window"].to_numpy()
    cum_req = np.cumsum(r_win)
    cum_rej = np.cumsum(r_win & r_rej)
    start = run.summary["start"]

    # The map, legend and title are drawn once by matplotlib; each frame is that picture
    # with the vehicles and requests stamped in by numpy and the clock by Pillow (drawing
    # every frame through matplotlib costs ~0.5 s a frame with 8000 vehicles).
    fig, ax = plt.subplots(figsize=(7, 8), dpi=args.dpi)
    draw_outlines(ax, zones)
    scale_bar(ax)
    for s in STATES:
        ax.scatter([], [], s=12, c=STATE_COLOURS[s], label=s.replace("_", " "))
    ax.scatter([], [], s=12, c="#555555", label="request")
    ax.scatter([], [], s=18, c="#d62728", marker="x", label="rejected")
    ax.legend(loc="upper left", fontsize=7, markerscale=1.2, framealpha=0.8)
    ax.set_title(run.label, fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    background = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    height, width = background.shape[:2]
    to_px = ax.transData.transform
    box = ax.get_window_extent()
    clip = (int(box.x0) + 2, int(height - box.y1) + 2, int(box.x1) - 2, int(height - box.y0) - 2)
    plt.close(fig)

    def pixels(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(x) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        p = to_px(np.column_stack([x, y]))
        return np.round(p[:, 0]).astype(np.int64), np.round(height - p[:, 1]).astype(np.int64)

    def stamp(img: np.ndarray, px: np.ndarray, py: np.ndarray, rgb: np.ndarray, offsets) -> None:
        for dx, dy in offsets:
            cx, cy = px + dx, py + dy
            ok = (cx >= clip[0]) & (cx < clip[2]) & (cy >= clip[1]) & (cy < clip[3])
            img[cy[ok], cx[ok]] = rgb[ok] if rgb.ndim == 2 else rgb

    square = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    cross = [(d, d) for d in range(-3, 4)] + [(d, -d) for d in range(-3, 4)]
    palette_rgb = (palette[:, :3] * 255).astype(np.uint8)
    grey, red = np.array([85, 85, 85], np.uint8), np.array([214, 39, 40], np.uint8)
    font = ImageFont.load_default()

    def frame(i: int) -> Image.Image:
        t = times[i]
        img = background.copy()
        a, b = np.searchsorted(t_all, [t, t + 1])
        px, py = pixels(lon[a:b], lat[a:b])
        stamp(img, px, py, palette_rgb[state_idx[a:b]], square)
        prev = times[i - 1] if i > 0 else t - every_s
        ra, rb = np.searchsorted(r_t, [prev, t])
        rej = r_rej[ra:rb]
        qx, qy = pixels(r_lon[ra:rb], r_lat[ra:rb])
        stamp(img, qx[~rej], qy[~rej], grey, [(0, 0), (1, 0), (0, 1), (1, 1)])
        stamp(img, qx[rej], qy[rej], red, cross)
        counts = np.bincount(state_idx[a:b], minlength=4)
        n = cum_req[rb - 1] if rb > 0 else 0
        rate = (cum_rej[rb - 1] / n) if n else 0.0
        when = start + datetime.timedelta(seconds=int(t))
        text = (f"{when:%a %Y-%m-%d %H:%M}\nreject rate so far {rate:6.1%}\n"
                + "\n".join(f"{s.replace('_', ' '):>10} {c:6d}" for s, c in zip(STATES, counts)))
        im = Image.fromarray(img)
        draw = ImageDraw.Draw(im)
        x0 = clip[2] - 190
        draw.rectangle((x0 - 6, clip[1] + 4, clip[2] - 4, clip[1] + 92), fill=(255, 255, 255))
        draw.multiline_text((x0, clip[1] + 8), text, fill=(0, 0, 0), font=font)
        return im

    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".gif":
        # One fixed palette (the background's colours plus the markers') keeps frames
        # consistent and quantising cheap.
        pal = Image.fromarray(background).quantize(colors=248, dither=Image.Dither.NONE)
        extra = np.concatenate([palette_rgb, grey[None], red[None], [[0, 0, 0], [255, 255, 255]]])
        lut = pal.getpalette()[: 3 * 248] + [int(v) for v in extra.ravel()]
        pal.putpalette(lut + [0] * (768 - len(lut)))
        frames = (frame(i).quantize(palette=pal, dither=Image.Dither.NONE) for i in range(len(times)))
        first = next(frames)
        first.save(out, save_all=True, append_images=frames, duration=int(1000 / args.fps), loop=0,
                   optimize=False)
    else:
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", str(args.fps), "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(out)]
        with subprocess.Popen(cmd, stdin=subprocess.PIPE) as ff:
            for i in range(len(times)):
                ff.stdin.write(np.asarray(frame(i)).tobytes())
            ff.stdin.close()
            if ff.wait() != 0:
                print(f"animate: ffmpeg failed writing {out}", file=sys.stderr)
                return 1
    took = time.perf_counter() - started
    vehicles = pos["vehicle_id"].n_unique()
    print(f"animate: {out}: {len(times)} frames, {vehicles} vehicles, {took:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
