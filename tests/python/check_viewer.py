"""Checks the offline viewer in a real browser (headless Chromium, no network).

Usage: check_viewer.py RUN OUT_DIR

Builds OUT_DIR/viewer.html from RUN (a run with positions.parquet) with
analysis/viewer/build.py, then:
1. the page holds no http(s) reference to a script or style (it must work offline);
2. Chromium opens it from disk with `#selftest`: the page moves its own time slider
   (dispatching `input` events) from the first frame to the middle one and records in
   <body data-selftest> how many canvas pixels changed; the DOM is read back with
   --dump-dom: no error counted (window.onerror) and vehicles drawn;
3. screenshots at two times (`#t=0` and the middle frame, via the page's `#t=` hook):
   valid PNGs, not one colour, and different from each other; kept as
   OUT_DIR/viewer_t0.png and OUT_DIR/viewer_tmid.png (CI artefacts);
4. Chromium's console log (--enable-logging=stderr) has no `Uncaught` error;
5. the forecast layers (RUN with forecast.parquet, `output.forecast`): the page embeds
   the forecast updates, opens with `#layer=forecast` and `#layer=imbalance` without
   errors, and draws the zones differently from `#layer=none` at the same time;
6. --max-points 5000: the page is thinned with a printed note.
Chromium runs with --no-sandbox (CI containers run as root) and a throw-away profile.
Exits non-zero naming each failure.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image, ImageChops

ROOT = Path(__file__).resolve().parents[2]
failures: list[str] = []


def check(ok: bool, what: str) -> None:
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        if shutil.which(name):
            return name
    sys.exit("check_viewer: no Chromium on PATH (Debian: apt-get install chromium)")


def browse(page: Path, fragment: str, *extra: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--disable-extensions", "--enable-logging=stderr", "--v=0",
               f"--user-data-dir={profile}", "--window-size=1250,960", *extra,
               f"{page.resolve().as_uri()}#{fragment}"]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def main(argv: list[str]) -> int:
    run_dir, out = Path(argv[0]), Path(argv[1])
    out.mkdir(parents=True, exist_ok=True)
    page = out / "viewer.html"
    r = subprocess.run([sys.executable, str(ROOT / "analysis/viewer/build.py"), str(run_dir),
                        "--out", str(page)], capture_output=True, text=True)
    check(r.returncode == 0, f"build.py: {(r.stdout + r.stderr).strip()[-300:]}")
    text = page.read_text()
    remote = re.findall(r"<(?:script|link)[^>]+(?:src|href)=[\"']https?:", text)
    check(not remote, f"no remote scripts or styles ({len(remote)} found)")

    r = browse(page, "selftest", "--dump-dom")
    body = re.search(r"<body([^>]*)>", r.stdout)
    attrs = dict(re.findall(r'data-([\w-]+)="([^"]*)"', body.group(1))) if body else {}
    check(attrs.get("errors") == "0", f"no page errors (data-errors={attrs.get('errors')})")
    test = json.loads(html.unescape(attrs.get("selftest", "{}")) or "{}")
    check(test.get("vehicles_drawn", 0) > 0, f"vehicles drawn: {test.get('vehicles_drawn')}")
    check(test.get("changed_pixels", 0) > 100,
          f"moving the slider changed {test.get('changed_pixels')} canvas pixels")
    frames = int(test.get("frames", 1))

    shots = []
    for name, frag in (("viewer_t0.png", "t=0"), ("viewer_tmid.png", f"t={frames // 2}")):
        path = out / name
        r = browse(page, frag, f"--screenshot={path}")
        console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln and "Uncaught" in ln]
        check(not console, f"{name}: no uncaught console errors {console[:2]}")
        check(path.is_file(), f"{name} written")
        if path.is_file():
            im = Image.open(path).convert("RGB")
            check(len(im.getcolors(1 << 20) or []) > 10, f"{name}: not one colour")
            shots.append(im)
    if len(shots) == 2:
        diff = ImageChops.difference(*shots).getbbox()
        check(diff is not None, f"the two times differ on screen (box {diff})")

    data = json.loads(re.search(r'<script id="movi-data"[^>]*>(.*?)</script>', text, re.S)
                      .group(1).replace("<\\/", "</"))
    fc = data.get("forecast") or {}
    check(len(fc.get("times", [])) > 1 and any(any(v > 0 for v in row) for row in fc.get("rate", [])),
          f"forecast layers embedded ({len(fc.get('times', []))} updates)")
    mid = frames // 2
    layer_shots = {}
    for layer in ("none", "forecast", "imbalance"):
        path = out / f"viewer_{layer}.png"
        r = browse(page, f"layer={layer}&t={mid}", f"--screenshot={path}")
        console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln and "Uncaught" in ln]
        check(not console and path.is_file(), f"layer {layer}: drawn, no console errors {console[:2]}")
        if path.is_file():
            layer_shots[layer] = Image.open(path).convert("RGB")
    for layer in ("forecast", "imbalance"):
        if layer in layer_shots and "none" in layer_shots:
            box = ImageChops.difference(layer_shots["none"], layer_shots[layer]).getbbox()
            check(box is not None, f"layer {layer} colours the zones (differs from none: {box})")

    r = subprocess.run([sys.executable, str(ROOT / "analysis/viewer/build.py"), str(run_dir),
                        "--out", str(out / "thin.html"), "--max-points", "5000"],
                       capture_output=True, text=True)
    check(r.returncode == 0 and "thinned" in r.stdout, f"--max-points thins with a note: {r.stdout.strip()}")
    if failures:
        print(f"check_viewer: {len(failures)} failure(s)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
