"""Speed of the Python environments (a benchmark, not a test; numbers go in the README).

1. The synthetic default day through movi.FleetEnv with a no-op agent, against the same
   day through the CLI (`movi run --policy none`; pass --movi PATH to its binary). Target:
   at most 1.5 × the CLI's time.
2. movi.VehicleAgentsEnv: the cost of building the observations of the deciding vehicles
   (core.observe plus the per-agent dicts), per deciding vehicle. Target: at most 20 µs.
3. With --paper: what handing a paper-scale day's tables to Python costs (8000 vehicles,
   400 k requests, every table written): the run, then reading its Parquet files back
   with Polars, which is what movi.run does instead of zero-copy Arrow.

    python benches/python_envs.py --movi target/release/movi [--agents-minutes 120] [--paper]
"""

import argparse
import json
import os
import resource
import subprocess
import tempfile
import time
from pathlib import Path

import polars as pl

import movi


def fleet_day(movi_bin):
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        subprocess.run([movi_bin, "run", "--quiet", "--out", d], check=True)
        cli = time.perf_counter() - t
    env = movi.FleetEnv()
    t = time.perf_counter()
    env.reset()
    steps, done = 0, False
    noop = env.noop()
    while not done:
        _, _, done, _, _ = env.step(noop)
        steps += 1
    gym = time.perf_counter() - t
    print(f"default day: CLI {cli:.2f} s, FleetEnv no-op {gym:.2f} s ({steps} steps): {gym / cli:.2f}×")


def agents(minutes):
    env = movi.VehicleAgentsEnv({"sim": {"duration_min": 30 + minutes}})
    env.reset(seed=1)
    spent, deciders, ticks = 0.0, 0, 0
    while env.agents:
        t = time.perf_counter()
        obs, _ = env._observe()
        spent += time.perf_counter() - t
        deciders += len(env._due)
        ticks += 1
        env.step({})
    print(
        f"VehicleAgentsEnv: {deciders} decisions over {ticks} ticks, "
        f"{spent / max(deciders, 1) * 1e6:.1f} µs of observation per deciding vehicle"
    )


def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def paper_tables():
    config = {"fleet": {"size": 8000}, "synthetic": {"weekday_requests": 400000.0}}
    with tempfile.TemporaryDirectory() as d:
        c0, t0 = cpu(), time.perf_counter()
        movi._movi.run("json", json.dumps(config), d)
        c1, t1 = cpu(), time.perf_counter()
        frames = {f.stem: pl.read_parquet(f) for f in sorted(Path(d).glob("*.parquet"))}
        c2, t2 = cpu(), time.perf_counter()
        mb = sum(os.path.getsize(f) for f in Path(d).glob("*.parquet")) / 1e6
        mem = sum(df.estimated_size() for df in frames.values()) / 1e6
    rows = {k: v.height for k, v in frames.items()}
    print(
        f"paper-scale day: run {t1 - t0:.2f} s wall / {c1 - c0:.2f} s CPU; reading its "
        f"{len(frames)} tables ({rows}; {mb:.1f} MB Parquet, {mem:.1f} MB in Polars) "
        f"{t2 - t1:.3f} s wall / {c2 - c1:.3f} s CPU: {(c2 - c1) / (c1 - c0) * 100:.1f} % "
        f"of the run's CPU"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--movi", default="target/release/movi")
    ap.add_argument("--agents-minutes", type=int, default=120)
    ap.add_argument("--paper", action="store_true")
    ap.add_argument("--skip-envs", action="store_true")
    a = ap.parse_args()
    if not a.skip_envs:
        fleet_day(a.movi)
        agents(a.agents_minutes)
    if a.paper:
        paper_tables()
