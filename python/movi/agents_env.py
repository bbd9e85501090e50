"""``movi.VehicleAgentsEnv``: the paper's per-vehicle agents as a PettingZoo ``ParallelEnv``.

Agents are the vehicles (``"vehicle_<id>"``), all live for the whole day. A step is a tick
at which some vehicles are due to decide (idle, and ``dqn.action_cycle_min`` minutes since
their last decision); their observations are the DQN's inputs, built by the same Rust code
(``movi_systems::policies::dqn::features``):

- ``main``: the 15 main planes around the vehicle's region, float32 (15, 23, 23);
- ``aux``: the 11 auxiliary planes, float32 (11, 15, 15);
- ``action_mask``: int8 (225,), 1 for the sensible moves (staying, index 112, always).

Action: ``Discrete(225)``, a move of (a // 15 − 7) region rows and (a % 15 − 7) columns.
Vehicles not due get a mask that only allows staying, and zero planes; their actions are
ignored. A masked move counts in ``infos[agent]["invalid_commands"]`` (shared) and the
vehicle stays. Rewards are training's: λ per pickup − dispatch minutes between a vehicle's
decisions, paid when it next decides (or at the end of the day).

``sequential=False`` (default): every due vehicle of a tick reads the maps as they were at
the start of the tick, and all act in one ``step``. ``sequential=True``: the paper's
Algorithm 2, as the Rust ``dqn`` policy runs it — the due vehicles of a tick decide one
after another in id order, one per ``step`` (only that vehicle is due; simulated time stands
still until the tick's last vehicle has acted), each observing the supply and idle maps
updated by the moves before it (the ``dqn`` policy's own update code). ``infos[a]["tick_done"]``
says whether the step ended the tick.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import _movi
from ._run import config_args

STAY = 112


class VehicleAgentsEnv(ParallelEnv):
    """Per-vehicle dispatch agents (see the module docs)."""

    metadata = {"name": "movi_vehicle_agents_v0", "render_modes": []}

    def __init__(self, config=None, scenario=None, sequential=False):
        kind, text = config_args(config)
        self.sequential = bool(sequential)
        self._core = _movi.AgentsCore(
            kind,
            text,
            scenario=None if scenario is None else str(scenario),
            sequential=self.sequential,
        )
        self.possible_agents = [f"vehicle_{i}" for i in range(self._core.fleet())]
        self.agents = []
        self._obs_space = spaces.Dict(
            {
                "main": spaces.Box(-np.inf, np.inf, (15, 23, 23), np.float32),
                "aux": spaces.Box(-np.inf, np.inf, (11, 15, 15), np.float32),
                "action_mask": spaces.Box(0, 1, (225,), np.int8),
            }
        )
        self._act_space = spaces.Discrete(225)
        self._idle_obs = {
            "main": np.zeros((15, 23, 23), np.float32),
            "aux": np.zeros((11, 15, 15), np.float32),
            "action_mask": np.eye(1, 225, STAY, dtype=np.int8)[0],
        }
        for v in self._idle_obs.values():
            v.setflags(write=False)
        self._rng = None
        self._due = np.zeros(0, np.uint32)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is not None:
            seed = int(self._rng.integers(0, 2**63 - 1))
        self._core.reset(seed)
        self.agents = list(self.possible_agents)
        obs, rewards = self._observe()
        return obs, self._infos(0, True)

    def _observe(self):
        ids, rewards = self._core.agents()
        self._due = ids
        main, aux, mask = self._core.observe()
        obs = dict.fromkeys(self.agents, self._idle_obs)
        rew = dict.fromkeys(self.agents, 0.0)
        for k, v in enumerate(ids.tolist()):
            name = self.possible_agents[v]
            obs[name] = {"main": main[k], "aux": aux[k], "action_mask": mask[k]}
            rew[name] = float(rewards[k])
        return obs, rew

    def _infos(self, invalid, tick_done):
        due = set(self._due.tolist())
        return {
            a: {"due": i in due, "invalid_commands": invalid, "tick_done": tick_done}
            for i, a in enumerate(self.agents)
        }

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        acts = np.full(len(self._due), -1, np.int64)
        for k, v in enumerate(self._due.tolist()):
            a = actions.get(self.possible_agents[v])
            if a is None:
                continue
            a = np.asarray(a)
            if a.shape != () or a.dtype.kind not in "iu" or not 0 <= int(a) < 225:
                raise ValueError(
                    f"action of {self.possible_agents[v]}: expected a move index in 0..225, got {a!r}"
                )
            acts[k] = int(a)
        moves, invalid, terminated, final, advanced = self._core.step(acts)
        if terminated:
            agents = self.agents
            rew = dict.fromkeys(agents, 0.0)
            for v, r in final:
                rew[self.possible_agents[v]] = float(r)
            obs = dict.fromkeys(agents, self._idle_obs)
            self._due = np.zeros(0, np.uint32)
            infos = self._infos(invalid, True)
            self.agents = []
            return obs, rew, dict.fromkeys(agents, True), dict.fromkeys(agents, False), infos
        obs, rew = self._observe()
        infos = self._infos(invalid, advanced)
        false = dict.fromkeys(self.agents, False)
        return obs, rew, false, dict(false), infos
