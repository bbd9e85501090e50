#!/usr/bin/env python3
"""Time and memory of a simulated day against scale, from benches/scaling.sh's CSV.

Usage:
    python3 analysis/scaling.py CSV --out PNG [--table]

CSV has one row per run: city, scale, vehicles, requests, run, wall_s, cpu_s, maxrss_mb,
commit. Per city and scale the median over runs is plotted (log-log): CPU seconds and peak
RSS against scale, each with the linear reference through the 1× point (time × k), so a
curve above its dashed line grows faster than linearly. Wall time is drawn faint: on a
loaded machine it measures the other processes too. `--table` also prints the medians as a
Markdown table (the README's Scaling table).
"""

import argparse
import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def medians(path: Path) -> dict[str, list[dict]]:
    """city -> rows (scale ascending) of per-scale medians over runs."""
    groups: dict[tuple[str, float], list[dict]] = defaultdict(list)
    with path.open() as f:
        for row in csv.DictReader(f):
            groups[(row["city"], float(row["scale"]))].append(row)
    order = list(dict.fromkeys(city for city, _ in groups))  # cities as the CSV lists them
    out: dict[str, list[dict]] = {}
    for (city, scale), rows in sorted(groups.items(),
                                      key=lambda g: (order.index(g[0][0]), g[0][1])):
        med = {k: statistics.median(float(r[k]) for r in rows)
               for k in ("vehicles", "requests", "wall_s", "cpu_s", "maxrss_mb")}
        out.setdefault(city, []).append({"scale": scale, "runs": len(rows), **med})
    return out


def table(data: dict[str, list[dict]]) -> str:
    lines = ["| city | scale | vehicles | requests (after warm-up) | runs | CPU | vs 1× | "
             "wall | peak RSS |", "|---|---|---|---|---|---|---|---|---|"]
    for city, rows in data.items():
        base = next((r for r in rows if r["scale"] == 1), rows[0])
        for r in rows:
            rss = r["maxrss_mb"]
            rss_s = f"{rss / 1024:.2f} GB" if rss >= 1024 else f"{rss:.0f} MB"
            lines.append(
                f"| {city} | {r['scale']:g}× | {r['vehicles']:,.0f} | {r['requests']:,.0f} | "
                f"{r['runs']} | {r['cpu_s']:.1f} s | {r['cpu_s'] / base['cpu_s']:.1f}× | "
                f"{r['wall_s']:.0f} s | {rss_s} |".replace(",", " "))
    return "\n".join(lines)


def plot(data: dict[str, list[dict]], out: Path) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    for i, (city, rows) in enumerate(data.items()):
        color = f"C{i}"
        k = [r["scale"] for r in rows]
        base = next((r for r in rows if r["scale"] == 1), rows[0])
        lin = [s / base["scale"] for s in k]
        a.plot(k, [r["cpu_s"] for r in rows], "o-", color=color, label=f"{city}: CPU")
        a.plot(k, [r["wall_s"] for r in rows], "s:", color=color, alpha=0.35,
               label=f"{city}: wall")
        a.plot(k, [base["cpu_s"] * x for x in lin], "--", color=color, alpha=0.6,
               label=f"{city}: linear from 1×")
        b.plot(k, [r["maxrss_mb"] for r in rows], "o-", color=color, label=f"{city}: peak RSS")
        b.plot(k, [base["maxrss_mb"] * x for x in lin], "--", color=color, alpha=0.6,
               label=f"{city}: linear from 1×")
        for r in rows:
            a.annotate(f"{r['cpu_s'] / base['cpu_s']:.1f}×", (r["scale"], r["cpu_s"]),
                       textcoords="offset points", xytext=(4, -12), fontsize=8, color=color)
    for ax, label in ((a, "seconds for one simulated day"), (b, "peak RSS, MB")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({r["scale"] for rows in data.values() for r in rows})
        ax.set_xticks(ticks, [f"{t:g}×" for t in ticks])
        ax.minorticks_off()
        ax.set_xlabel("scale (× the paper's 8000 vehicles and ~400 k requests a day)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    a.set_title("Time (median over runs)")
    b.set_title("Memory (median over runs)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("csv", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="the PNG to write")
    ap.add_argument("--table", action="store_true", help="print the medians as Markdown")
    a = ap.parse_args()
    data = medians(a.csv)
    if not data:
        sys.exit(f"{a.csv}: no rows")
    plot(data, a.out)
    print(a.out)
    if a.table:
        print(table(data))


if __name__ == "__main__":
    main()
