#!/usr/bin/env python3
"""Where a day's CPU goes at each scale: perf samples of benches/scaling.sh, by stage.

    PERF_DIR=target/scaling/perf benches/scaling.sh target/scaling/scaling.csv
    python3 benches/scaling_profile.py target/scaling/scaling.csv target/scaling/perf synthetic 1 10

Reads `perf report --no-children --sort symbol` of PERF_DIR/CITY-K.data for each scale K,
sorts the symbols' self-time shares into stages by name (first matching pattern wins),
and turns shares into seconds with the run's CPU time from the CSV. A stage whose seconds
grow faster than the scale is what makes the whole day grow faster than linearly. With
`perf record -F 49` a 20-second run holds about 1000 samples: shares of a few per cent are
±1 point.
"""

import csv
import re
import subprocess
import sys

STAGES = [
    ("match: BucketIndex, match_requests", r"BucketIndex|match_requests"),
    ("routing: fast_paths queries", r"fast_paths"),
    ("snapping to nodes: rstar", r"rstar"),
    ("moving: Trajectory, move_vehicles", r"Trajectory|move_vehicles"),
    ("record", r"record|Recorder"),
    ("allocator", r"malloc|free|_int_|realloc|unlink_chunk|consolidate"),
    ("learned ETA / demand models: candle, gemm", r"candle|gemm"),
    ("generating city and day", r"synthetic|assemble|rand"),
]


def shares(path: str) -> dict[str, float]:
    out = subprocess.run(
        ["perf", "report", "-i", path, "--no-children", "--sort", "symbol", "--stdio"],
        capture_output=True, text=True, check=True).stdout
    got = {name: 0.0 for name, _ in STAGES} | {"kernel": 0.0, "other": 0.0}
    for line in out.splitlines():
        m = re.match(r"\s+([\d.]+)%\s+\[(.)\]\s+(.*\S)", line)
        if not m:
            continue
        pct, kind, sym = float(m[1]), m[2], m[3]
        if kind == "k":
            got["kernel"] += pct
            continue
        name = next((n for n, pat in STAGES if re.search(pat, sym)), "other")
        got[name] += pct
    return got


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    csv_path, perf_dir, city, scales = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    cpu = {r["scale"]: float(r["cpu_s"]) for r in csv.DictReader(open(csv_path))
           if r["city"] == city}
    got = {k: shares(f"{perf_dir}/{city}-{k}.data") for k in scales}
    first, last = scales[0], scales[-1]
    print("| stage (symbols) | " + " | ".join(f"{k}×: CPU s (share)" for k in scales)
          + f" | {last}× / {first}× |")
    print("|---" * (len(scales) + 2) + "|")
    for name in got[first]:
        secs = [got[k][name] / 100 * cpu[k] for k in scales]
        growth = f"{secs[-1] / secs[0]:.1f}×" if secs[0] > 0 else "-"
        cells = " | ".join(f"{s:.1f} ({got[k][name]:.0f} %)" for s, k in zip(secs, scales))
        print(f"| {name} | {cells} | {growth} |")
    print("| whole day | " + " | ".join(f"{cpu[k]:.1f}" for k in scales)
          + f" | {cpu[last] / cpu[first]:.1f}× |")


if __name__ == "__main__":
    main()
