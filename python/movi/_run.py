"""``movi.run`` and ``movi.default_config``: the CLI's run, from Python."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from . import _movi

TABLES = ("summary", "timeseries", "requests", "vehicles")


def config_args(config) -> tuple[str, str]:
    """(kind, text) for the Rust side: a dict, a TOML path, a TOML string, or None."""
    if config is None:
        return ("default", "")
    if isinstance(config, dict):
        return ("json", json.dumps(config))
    if isinstance(config, os.PathLike):
        return ("path", os.fspath(config))
    if isinstance(config, str):
        looks_like_path = "\n" not in config and "=" not in config
        if looks_like_path:
            return ("path", config)
        return ("toml", config)
    raise TypeError(
        f"config: expected a dict, a TOML path or a TOML string, got {type(config).__name__}"
    )


def default_config() -> dict:
    """The documented default configuration (``movi config``), as a dict."""
    return json.loads(_movi.default_config_json())


@dataclass
class RunResult:
    """A finished run: its tables as Polars DataFrames and its manifest."""

    summary: pl.DataFrame
    timeseries: pl.DataFrame
    requests: pl.DataFrame | None
    vehicles: pl.DataFrame | None
    manifest: dict
    out: Path | None = None
    extra: dict[str, pl.DataFrame] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _qualname(policy: Any) -> str:
    cls = type(policy)
    return f"python:{cls.__module__}.{cls.__qualname__}"


def run(
    config=None,
    scenario: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    seed: int | None = None,
    policy: Any = None,
) -> RunResult:
    """Simulates one scenario, as ``movi run``.

    config: a dict (any subset of :func:`default_config`), a TOML file path or a TOML
        string; unknown keys and bad values raise :class:`ConfigError` with the CLI's
        message. None: the defaults.
    scenario: a prepared scenario directory (``movi prepare``); None: the synthetic city.
    out: also keep the output files (Parquet tables, manifest.json) in this directory.
    seed: the root seed (overrides the config's).
    policy: an object with ``decide(observation) -> commands`` (an iterable of
        ``(vehicle_id, x, y)``), asked every ``policy.cycle_min`` minutes (default
        ``dispatch.cycle_min``); the outputs name it ``python:<module>.<qualname>``.

    A ``dqn`` / ``dqn-star`` run whose config does not set ``dispatch.lambda`` runs at the
    λ its Q-network was trained with, as ``movi run`` (``RunResult.notes`` says so; lines
    starting ``warning:`` are also issued as Python warnings); a λ the network was not
    trained with is a :class:`ConfigError` naming both.

    The tables are the files the run wrote, read back with Polars (the Parquet bytes are
    the CLI's; reading them is not zero-copy).
    """
    kind, text = config_args(config)
    keep = out is not None
    out_dir = Path(out) if keep else Path(tempfile.mkdtemp(prefix="movi-run-"))
    try:
        _, notes = _movi.run(
            kind,
            text,
            str(out_dir),
            scenario=None if scenario is None else os.fspath(scenario),
            seed=seed,
            policy=policy,
            policy_name=None if policy is None else _qualname(policy),
            cycle_min=getattr(policy, "cycle_min", None) if policy is not None else None,
        )
        frames = {}
        extra = {}
        for f in sorted(out_dir.glob("*.parquet")):
            df = pl.read_parquet(f)
            if f.stem in TABLES:
                frames[f.stem] = df
            else:
                extra[f.stem] = df
        manifest = json.loads((out_dir / "manifest.json").read_text())
        for n in notes:
            if n.startswith("warning: "):
                warnings.warn(n[len("warning: ") :], stacklevel=2)
    finally:
        if not keep:
            shutil.rmtree(out_dir, ignore_errors=True)
    return RunResult(
        summary=frames["summary"],
        timeseries=frames["timeseries"],
        requests=frames.get("requests"),
        vehicles=frames.get("vehicles"),
        manifest=manifest,
        out=out_dir if keep else None,
        extra=extra,
        notes=notes,
    )
