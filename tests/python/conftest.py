"""Shared fixtures of the movi Python tests: a small synthetic city (fast in debug builds)."""

import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def small_config(**overrides):
    """80 vehicles, 4000 requests a weekday, 2 h simulated after a 30 min warm-up."""
    c = {
        "seed": 7,
        "sim": {"duration_min": 150, "warmup_min": 30},
        "fleet": {"size": 80},
        "synthetic": {"weekday_requests": 4000.0},
    }
    for k, v in overrides.items():
        c.setdefault(k, {}).update(v) if isinstance(v, dict) else c.__setitem__(k, v)
    return c


@pytest.fixture
def config():
    return small_config()


@pytest.fixture(scope="session")
def movi_bin():
    """The CLI built from this checkout (MOVI_BIN overrides)."""
    env = os.environ.get("MOVI_BIN")
    candidates = [env] if env else [ROOT / "target/debug/movi", ROOT / "target/release/movi"]
    for c in candidates:
        if c and Path(c).exists():
            return str(c)
    found = shutil.which("movi")
    if found:
        return found
    pytest.fail("no movi binary: build it with `cargo build` or set MOVI_BIN")
