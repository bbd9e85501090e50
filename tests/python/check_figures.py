"""Checks the PNGs that analysis/figures.py wrote. Usage: check_figures.py FIG_DIR [NAME...]

Every NAME given (e.g. `metrics_vs_lambda.png`) and every file listed in FIG_DIR/figures.txt
(written by figures.py) must exist, be non-empty, start with the PNG signature and have a
plausible IHDR size. Exits non-zero naming each failure."""

import struct
import sys
from pathlib import Path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def problem(path: Path) -> str | None:
    if not path.is_file():
        return "missing"
    data = path.read_bytes()
    if not data:
        return "empty"
    if not data.startswith(PNG_SIGNATURE):
        return "not a PNG (bad signature)"
    if data[12:16] != b"IHDR":
        return "no IHDR chunk"
    width, height = struct.unpack(">II", data[16:24])
    if not (100 <= width <= 10000 and 100 <= height <= 10000):
        return f"implausible size {width}x{height}"
    return None


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    fig_dir = Path(argv[0])
    listing = fig_dir / "figures.txt"
    if not listing.is_file():
        print(f"check_figures: {listing} missing (figures.py writes it)", file=sys.stderr)
        return 1
    listed = [line.strip() for line in listing.read_text().splitlines() if line.strip()]
    names = list(dict.fromkeys(argv[1:] + listed))
    if not names:
        print("check_figures: no figure expected and none listed", file=sys.stderr)
        return 1
    failures = [(n, p) for n in names if (p := problem(fig_dir / n))]
    unlisted = [n for n in argv[1:] if n not in listed]
    for n, p in failures:
        print(f"check_figures: {fig_dir / n}: {p}", file=sys.stderr)
    for n in unlisted:
        print(f"check_figures: {n} expected but not in figures.txt", file=sys.stderr)
    if failures or unlisted:
        return 1
    print(f"check_figures: {len(names)} PNG(s) OK in {fig_dir}: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
