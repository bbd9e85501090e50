#!/usr/bin/env python3
"""movi's day through simobility 0.3.0: the peer comparison of benches/peers/run.sh.

Two steps, so that the timed one does only what simobility itself would do:

    python simobility_day.py export RUN_DIR DAY_DIR     # untimed: movi's requests and fleet
    python simobility_day.py run DAY_DIR [--json OUT]   # timed: the day in simobility

`export` reads a `movi run --out RUN_DIR` directory (requests.parquet must be on, the
default) and writes DAY_DIR/day.parquet (one row per request, in movi's replay order
(request_s, request_id): its tick, pickup and drop-off lon/lat, recorded ride seconds,
whether it counts after the warm-up) and DAY_DIR/day.json (fleet size, the initial fleet,
the movement and matching parameters, movi's own counts for the same day).

`run` simulates the day with simobility's own core (Clock, Fleet, Vehicle, Booking,
BookingService, Dispatcher, Itinerary, Simulator, LinearRouter) and prints a JSON summary.
The only pieces written here are the ones simobility leaves to its user:

- the demand feed (`DayDemand.next()`: the tick's bookings, as simobility's ReplayDemand
  but from day.parquet and without its 100 m minimum trip length, which movi does not
  have);
- the matcher (`GreedyNearest`): movi's rule (matching.rs) — bookings in (time, id)
  order, each takes the nearest idle vehicle by straight-line distance (local
  equirectangular metres, as movi; ties to the smaller vehicle id), none within
  `max_pickup_km` → the booking expires at the next tick (BookingService with
  max_pending_time = 0, i.e. rejected). simobility's example GreedyMatcher scans every
  idle vehicle per booking with its router; this one scans them too, vectorised with numpy;
- the router (`ReplayRouter`, a LinearRouter): empty legs at movi's straight model
  (straight-line distance × detour at speed_kmh, i.e. LinearRouter at speed_kmh / detour),
  rides in their recorded duration, as movi does. simobility's clock is discrete: every
  leg is rounded up to whole ticks (movi keeps seconds).

Results come, as in simobility, from its state-change log: a logging handler keeps the
bookings' pickup ticks (mean wait) and nothing else.
"""

import argparse
import json
import logging
import math
import sys
from pathlib import Path

EARTH_M_PER_DEG = 6_371_008.8 * math.pi / 180.0


def export(run_dir: Path, day_dir: Path) -> None:
    """movi's run directory → day.parquet + day.json (what `run` consumes)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    manifest = json.loads((run_dir / "manifest.json").read_text())
    if not manifest.get("complete"):
        sys.exit(f"{run_dir}: manifest.json is not complete")
    cfg = manifest["config"]
    req = pq.read_table(run_dir / "requests.parquet")
    req = req.sort_by([("request_s", "ascending"), ("request_id", "ascending")])
    step = cfg["sim"]["step_s"]
    if step != 60:
        sys.exit(f"sim.step_s = {step}: the comparison uses 1-minute ticks")
    if cfg["dispatch"]["policy"] != "none":
        sys.exit("the comparison has no dispatch: run movi with --policy none")
    fleet = cfg["fleet"]["size"]
    if cfg["fleet"]["initial"] != "first_requests" or req.num_rows < fleet:
        sys.exit("the initial fleet must be the pickups of the first `fleet.size` requests")
    mv = cfg["movement"]
    if manifest.get("movement") != "straight":
        print(
            f"warning: movi ran with movement {manifest.get('movement')!r}; simobility "
            "moves on straight lines (run movi with --set movement.model=straight)",
            file=sys.stderr,
        )
    ticks = pc.divide(req["request_s"], pa.scalar(step, pa.int64()))
    day = pa.table(
        {
            "request_id": req["request_id"],
            "tick": ticks,
            "pickup_lon": req["origin_lon"],
            "pickup_lat": req["origin_lat"],
            "dropoff_lon": req["dest_lon"],
            "dropoff_lat": req["dest_lat"],
            "ride_s": req["ride_duration_s"],
            "in_window": req["in_window"],
        }
    )
    day_dir.mkdir(parents=True, exist_ok=True)
    pq.write_table(day, day_dir / "day.parquet")
    win = req.filter(req["in_window"])
    accepted = win.filter(pc.equal(win["status"], "accepted"))
    info = {
        "source": str(run_dir),
        "requests_all": req.num_rows,
        "duration_min": cfg["sim"]["duration_min"],
        "warmup_min": cfg["sim"]["warmup_min"],
        "start": cfg["sim"]["start"],
        "max_pickup_km": cfg["matching"]["max_pickup_km"],
        "detour": mv["detour"],
        "speed_kmh": mv["speed_kmh"],
        "fleet": [
            [lon, lat]
            for lon, lat in zip(
                req["origin_lon"].to_pylist()[:fleet], req["origin_lat"].to_pylist()[:fleet]
            )
        ],
        "movi": {
            "requests": win.num_rows,
            "accepted": accepted.num_rows,
            "rejected": win.num_rows - accepted.num_rows,
            "mean_wait_s": pc.mean(accepted["wait_s"]).as_py(),
        },
    }
    (day_dir / "day.json").write_text(json.dumps(info))
    print(f"{day_dir}: {req.num_rows} requests, {fleet} vehicles")


def simulate(day_dir: Path) -> dict:
    """The day in simobility; returns its counts (after the warm-up, as movi's)."""
    import numpy as np
    import pyarrow.parquet as pq
    from simobility.core import BookingService, Clock, Dispatcher, Fleet, Position, Vehicle
    from simobility.core.booking import Booking
    from simobility.core.loggers import get_simobility_logger
    from simobility.core.tools import basic_booking_itinerary
    from simobility.routers import LinearRouter
    from simobility.simulator.simulator import Context, Simulator

    info = json.loads((day_dir / "day.json").read_text())
    day = pq.read_table(day_dir / "day.parquet").to_pydict()
    n = len(day["tick"])
    lat0 = math.radians(sum(day["pickup_lat"][:1000]) / max(1, min(n, 1000)))
    kx, ky = EARTH_M_PER_DEG * math.cos(lat0), EARTH_M_PER_DEG

    class ReplayRouter(LinearRouter):
        """LinearRouter for empty legs; a ride (to a booking's drop-off) takes its record."""

        def __init__(self, clock, speed):
            super().__init__(clock, speed)
            self.rides = {}  # drop-off Position id -> (pickup Position, ride ticks)

        def estimate_duration(self, origin, destination):
            # Only the leg from the booking's pickup is its ride: once there, the engine
            # asks for a route from the drop-off to itself, which must take no time.
            ride = self.rides.get(destination.id)
            if ride is not None and origin == ride[0]:
                del self.rides[destination.id]
                return ride[1]
            return super().estimate_duration(origin, destination)

    class DayDemand:
        """The tick's bookings (simobility's ReplayDemand, from day.parquet)."""

        def __init__(self, clock, router):
            self.clock, self.router, self.cursor = clock, router, 0
            self.in_window = 0  # bookings made after the warm-up

        def next(self):
            now, out = self.clock.now, []
            while self.cursor < n and day["tick"][self.cursor] <= now:
                i = self.cursor
                self.cursor += 1
                pu = Position(day["pickup_lon"][i], day["pickup_lat"][i])
                do = Position(day["dropoff_lon"][i], day["dropoff_lat"][i])
                ride = max(1, math.ceil(day["ride_s"][i] / 60.0))
                self.router.rides[do.id] = (pu, ride)
                rid = str(day["request_id"][i])
                out.append(Booking(self.clock, pu, do, seats=1, booking_id=rid))
                self.in_window += day["in_window"][i]
            return out

    class GreedyNearest:
        """movi's matching rule on simobility's objects (module doc)."""

        def __init__(self, ctx, max_km):
            self.clock, self.fleet = ctx.clock, ctx.fleet
            self.bookings, self.dispatcher = ctx.booking_service, ctx.dispatcher
            self.max2 = (max_km * 1000.0) ** 2

        def step(self):
            pending = self.bookings.get_pending_bookings()
            if not pending:
                return []
            idle = [
                v
                for v in self.fleet.get_online_vehicles()
                if self.dispatcher.get_itinerary(v) is None
            ]
            if not idle:
                return []
            xy = np.array([v.position.coords for v in idle])
            x, y = xy[:, 0] * kx, xy[:, 1] * ky
            out = []
            for b in pending:
                d2 = (x - b.pickup.lon * kx) ** 2 + (y - b.pickup.lat * ky) ** 2
                i = int(np.argmin(d2))
                if d2[i] > self.max2:
                    continue
                x[i] = np.inf  # taken this tick
                out.append(basic_booking_itinerary(self.clock.now, idle[i], b))
            return out

    class Outcomes(logging.Handler):
        """Counts matches and waits after the warm-up from simobility's state-change log.

        A booking is matched in the tick it is made (max_pending_time = 0), so its match
        tick is its request tick.
        """

        def __init__(self, warm):
            super().__init__(logging.INFO)
            self.warm, self.matched, self.waiting = warm, 0, {}
            self.picked_up, self.wait_ticks = 0, 0

        def emit(self, record):
            m = record.msg
            if m["object_type"] != "booking" or m["clock_time"] < self.warm:
                return
            if m["to_state"] == "matched":
                self.matched += 1
                self.waiting[m["uuid"]] = m["clock_time"]
            elif m["to_state"] == "pickup":
                made = self.waiting.pop(m["uuid"], None)
                if made is not None:
                    self.picked_up += 1
                    self.wait_ticks += m["clock_time"] - made

    warm = info["warmup_min"]
    outcomes = Outcomes(warm)
    log = get_simobility_logger()
    log.setLevel(logging.INFO)
    log.addHandler(outcomes)
    log.propagate = False

    clock = Clock(time_step=1, time_unit="m", starting_time=info["start"])
    router = ReplayRouter(clock, speed=info["speed_kmh"] / info["detour"])
    fleet = Fleet(clock, router)
    for vid, (lon, lat) in enumerate(info["fleet"]):
        fleet.infleet(Vehicle(clock, vehicle_id=str(vid)), Position(lon, lat))
    ctx = Context(
        clock=clock,
        fleet=fleet,
        booking_service=BookingService(clock, max_pending_time=0),
        dispatcher=Dispatcher(),
    )
    demand = DayDemand(clock, router)
    Simulator(GreedyNearest(ctx, info["max_pickup_km"]), ctx).simulate(
        demand, info["duration_min"]
    )

    o = outcomes
    res = {
        "requests": demand.in_window,
        "accepted": o.matched,
        "rejected": demand.in_window - o.matched,
        "picked_up": o.picked_up,
        "mean_wait_s": 60.0 * o.wait_ticks / o.picked_up if o.picked_up else None,
        "warmup_min": warm,
        "vehicles": len(info["fleet"]),
        "ticks": clock.now,
    }
    return res


def report(out_dir: Path) -> str:
    """The results table from OUT_DIR/times.csv and each variant's counts (run.sh)."""
    import csv
    import statistics

    rows = list(csv.DictReader((out_dir / "times.csv").open()))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    lines = [
        "| day | sim | runs | CPU s (median) | wall s (median) | peak RSS MB | "
        "CPU µs / request | CPU µs / vehicle-tick | accepted | rejected | mean wait min |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ratios = []
    for v in variants:
        info = json.loads((out_dir / v / "day" / "day.json").read_text())
        peer = json.loads((out_dir / v / "simobility.json").read_text())
        counts = {"movi": info["movi"], "simobility": peer}
        n_all = info["requests_all"]  # both simulate the warm-up's requests too
        veh_ticks = len(info["fleet"]) * info["duration_min"]
        cpu = {}
        for sim in ("movi", "simobility"):
            rs = [r for r in rows if r["variant"] == v and r["sim"] == sim]
            c = statistics.median(float(r["user_s"]) + float(r["sys_s"]) for r in rs)
            w = statistics.median(float(r["wall_s"]) for r in rs)
            m = statistics.median(float(r["maxrss_kb"]) for r in rs) / 1024
            cpu[sim] = c
            k = counts[sim]
            wait = k["mean_wait_s"] / 60 if k["mean_wait_s"] is not None else float("nan")
            lines.append(
                f"| {v}: {len(info['fleet'])} vehicles, {n_all} requests | {sim} | {len(rs)} | "
                f"{c:.2f} | {w:.1f} | {m:.0f} | {1e6 * c / n_all:.1f} | "
                f"{1e6 * c / veh_ticks:.2f} | {k['accepted']} | {k['rejected']} | {wait:.2f} |"
            )
        ratios.append(f"{v}: simobility / movi CPU = {cpu['simobility'] / cpu['movi']:.0f}×")
    return "\n".join(lines + [""] + ratios) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="movi run directory -> simobility input")
    e.add_argument("run_dir", type=Path)
    e.add_argument("day_dir", type=Path)
    r = sub.add_parser("run", help="simulate the exported day with simobility")
    r.add_argument("day_dir", type=Path)
    r.add_argument("--json", type=Path, help="also write the summary here")
    p = sub.add_parser("report", help="results table of a run.sh output directory")
    p.add_argument("out_dir", type=Path)
    a = ap.parse_args()
    if a.cmd == "export":
        export(a.run_dir, a.day_dir)
    elif a.cmd == "report":
        print(report(a.out_dir), end="")
    else:
        res = simulate(a.day_dir)
        text = json.dumps(res)
        print(text)
        if a.json:
            a.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
