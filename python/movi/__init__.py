"""movi from Python: the Rust fleet-dispatch simulator's runs, environments and policies.

- :func:`run` simulates one scenario (the CLI's ``movi run``) and returns its tables as
  Polars DataFrames and its manifest as a dict; ``policy=obj`` runs a Python policy.
- :func:`prepare` and :func:`sweep` are ``movi prepare`` and ``movi sweep`` (the same
  Rust code): a scenario directory from TLC files, a hive-partitioned parameter sweep.
- :func:`default_config` is the documented default configuration, as a dict.
- :class:`FleetEnv` is a ``gymnasium.Env``: one step per dispatch decision point, a
  region-to-region flow matrix as the action.
- :class:`VehicleAgentsEnv` is a PettingZoo ``ParallelEnv``: the vehicles are the agents,
  observing the DQN's feature planes.

Every rule lives in the Rust crates; this package only converts values.
"""

from ._movi import ConfigError, MoviError
from ._batch import SweepResult, prepare, sweep
from ._run import RunResult, default_config, run

__all__ = [
    "ConfigError",
    "MoviError",
    "RunResult",
    "default_config",
    "run",
    "prepare",
    "sweep",
    "SweepResult",
    "FleetEnv",
    "VehicleAgentsEnv",
]


def __getattr__(name):
    # The environments import gymnasium / pettingzoo, optional dependencies.
    if name == "FleetEnv":
        from .fleet_env import FleetEnv

        return FleetEnv
    if name == "VehicleAgentsEnv":
        from .agents_env import VehicleAgentsEnv

        return VehicleAgentsEnv
    raise AttributeError(f"module 'movi' has no attribute {name!r}")
