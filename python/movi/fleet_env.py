"""``movi.FleetEnv``: a Gymnasium environment over the Rust simulator (``movi_systems::env``).

One step is one dispatch decision point (every ``dispatch.cycle_min`` minutes after the
warm-up); the ticks in between run in Rust.

Observation (a ``Dict`` of float32 arrays; maps are ``(rows, cols)`` of dispatch regions,
``dispatch.region_cells`` service cells a side, row 0 in the south):

- ``idle``: idle vehicles per region;
- ``recent_demand``: requests made in the last ``demand.horizon_min`` minutes;
- ``forecast_demand``: forecast requests over the next ``demand.horizon_min`` minutes;
- ``available_now`` / ``available_15`` / ``available_30``: vehicles free now, within 15,
  within 30 minutes, by the region where they will be free;
- ``time_of_day``: hour / 24, shape (1,);
- ``calendar``: sin, cos of the weekday and of the hour, shape (4,);
- ``vehicles``: the vehicle table, one row per vehicle in id order (N = ``fleet.size``):
  ``id`` uint32 (N,), ``position`` float32 (N, 2) local metres (x east, y north),
  ``region`` uint32 (N,) the region of the position, ``state`` uint8 (N,) (0 idle, 1 dispatched, 2 en route to a pickup, 3 occupied),
  ``available_at`` float64 (N,) simulated seconds when it is next free (now if idle).

Action, chosen by the constructor's ``action`` argument (R = rows × cols regions, region
id = row × cols + col; N vehicles):

- ``action="flow"`` (default): a ``Box`` ``(R, R)`` matrix of non-negative vehicle counts
  (integers; floats are floored): entry (i, j) sends that many idle vehicles of region i
  (lowest ids first) to region j (its lowest-η cell). The diagonal is ignored. Counts
  beyond the idle vehicles of i, targets the roads do not reach and orders the simulator
  drops are counted in ``info["invalid_commands"]``.
- ``action="targets"``: a ``MultiDiscrete([R + 1] * N)``: entry k is the region vehicle k
  should drive to (its lowest-η cell), or R (:attr:`FleetEnv.NO_ORDER` of the env) for no
  order; its own region means stay. Orders for vehicles the simulator will not dispatch
  (carrying or fetching a passenger) and unreachable target regions are counted in
  ``info["invalid_commands"]``. An idle or dispatched vehicle may be (re)directed.

Reward: ``dispatch.lambda`` × requests matched during the step − the planned minutes of
the moves the step ordered. ``terminated`` at the end of the simulated window
(``sim.duration_min``); ``truncated`` is never set. ``info`` carries the step's counts and
the running metrics (requests, accepted, rejected, dispatches, mean_wait_s).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _movi
from ._run import config_args

MAPS = (
    "idle",
    "recent_demand",
    "forecast_demand",
    "available_now",
    "available_15",
    "available_30",
)


class FleetEnv(gym.Env):
    """Centralised fleet dispatch as a Gymnasium environment (see the module docs)."""

    metadata = {"render_modes": []}

    ACTIONS = ("flow", "targets")

    def __init__(self, config=None, scenario=None, action="flow"):
        if action not in self.ACTIONS:
            raise ValueError(f"action: expected one of {self.ACTIONS}, got {action!r}")
        self.action_kind = action
        kind, text = config_args(config)
        self._core = _movi.FleetCore(kind, text, scenario=None if scenario is None else str(scenario))
        rows, cols = self._core.shape()
        self.rows, self.cols = rows, cols
        self.n_regions = rows * cols
        fleet = self._core.fleet()
        inf = np.float32(np.inf)
        obs = {m: spaces.Box(0.0, inf, (rows, cols), np.float32) for m in MAPS}
        obs["time_of_day"] = spaces.Box(0.0, 1.0, (1,), np.float32)
        obs["calendar"] = spaces.Box(-1.0, 1.0, (4,), np.float32)
        n = max(fleet, 1)
        obs["vehicles"] = spaces.Dict(
            {
                "id": spaces.Box(0, n - 1, (fleet,), np.uint32),
                "position": spaces.Box(-np.inf, np.inf, (fleet, 2), np.float32),
                "region": spaces.Box(0, max(self.n_regions - 1, 0), (fleet,), np.uint32),
                "state": spaces.Box(0, 3, (fleet,), np.uint8),
                "available_at": spaces.Box(0.0, np.inf, (fleet,), np.float64),
            }
        )
        self.observation_space = spaces.Dict(obs)
        self.n_vehicles = fleet
        #: The "targets" action's "no order" value (one past the last region id).
        self.NO_ORDER = self.n_regions
        if action == "flow":
            self.action_space = spaces.Box(
                0, fleet, (self.n_regions, self.n_regions), np.int64
            )
        else:
            self.action_space = spaces.MultiDiscrete(
                np.full(fleet, self.n_regions + 1, np.int64)
            )
        self._seeded = False
        self._done = True

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None and self._seeded:
            # A fresh episode from the environment's own generator (seeded by the last
            # explicit seed), so reset() sequences are reproducible too.
            seed = int(self.np_random.integers(0, 2**63 - 1))
        elif seed is not None:
            self._seeded = True
        # seed None on a never-seeded environment: the config's seed.
        obs = self._core.reset(seed)
        self._done = self._core.terminated()
        return obs, {"now_s": 0}

    def step(self, action):
        if self._done:
            raise gym.error.ResetNeeded(
                "step() after the episode ended (or before reset()): call reset()"
            )
        a = np.asarray(action)
        if self.action_kind == "targets":
            return self._step_targets(a)
        if a.dtype.kind not in "iuf":
            raise ValueError(
                f"action: expected a numeric array of vehicle counts, got dtype {a.dtype}"
            )
        if a.shape != (self.n_regions, self.n_regions):
            raise ValueError(
                f"action: expected shape ({self.n_regions}, {self.n_regions}) "
                f"(regions × regions), got {a.shape}"
            )
        a = np.ascontiguousarray(a, dtype=np.float64)
        if not np.isfinite(a).all():
            raise ValueError("action: NaN or infinite vehicle counts")
        if (a < 0).any():
            raise ValueError("action: negative vehicle counts")
        obs, reward, terminated, info = self._core.step(a)
        self._done = terminated
        return obs, float(reward), terminated, False, info

    def _step_targets(self, a):
        if a.dtype.kind not in "iu":
            raise ValueError(
                f"action: expected integer region ids (one per vehicle), got dtype {a.dtype}"
            )
        if a.shape != (self.n_vehicles,):
            raise ValueError(
                f"action: expected shape ({self.n_vehicles},) (one target per vehicle), "
                f"got {a.shape}"
            )
        if ((a < 0) | (a > self.NO_ORDER)).any():
            raise ValueError(
                f"action: region ids are 0..{self.n_regions - 1}, {self.NO_ORDER} for no order"
            )
        t = np.where(a == self.NO_ORDER, -1, a).astype(np.int64)
        obs, reward, terminated, info = self._core.step_targets(t)
        self._done = terminated
        return obs, float(reward), terminated, False, info

    def clone_state(self):
        """The simulation's state now, as bytes (a movi snapshot): `restore_state` goes
        back to it, for planning and rollouts from a state."""
        if self._done:
            raise gym.error.ResetNeeded("clone_state() after the episode ended: call reset()")
        return self._core.snapshot()

    def restore_state(self, state):
        """Goes back to a state `clone_state` returned in this episode (another
        episode's seed or configuration is refused)."""
        self._core.restore(bytes(state))
        self._done = self._core.terminated()

    def noop(self):
        """The action that moves nobody."""
        if self.action_kind == "targets":
            return np.full(self.n_vehicles, self.NO_ORDER, np.int64)
        return np.zeros((self.n_regions, self.n_regions), np.int64)
