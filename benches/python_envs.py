"""Speed of the Python environments (a benchmark, not a test; numbers go in the README).

1. The synthetic default day through movi.FleetEnv with a no-op agent, against the same
   day through the CLI (`movi run --policy none`; pass --movi PATH to its binary). Target:
   at most 1.5 × the CLI's time.
2. movi.VehicleAgentsEnv: the cost of building the observations of the deciding vehicles
   (core.observe plus the per-agent dicts), per deciding vehicle. Target: at most 20 µs.

    python benches/python_envs.py --movi target/release/movi [--agents-minutes 120]
"""

import argparse
import subprocess
import tempfile
import time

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


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--movi", default="target/release/movi")
    ap.add_argument("--agents-minutes", type=int, default=120)
    a = ap.parse_args()
    fleet_day(a.movi)
    agents(a.agents_minutes)
