"""``movi.prepare`` and ``movi.sweep``: the CLI's ``movi prepare`` and ``movi sweep``.

Both are thin wrappers: the Rust code the CLI runs (``movi_engine::prepared``,
``movi_systems::sweep``) does the work; errors are :class:`movi.ConfigError` (a bad
argument, axis, policy or network, naming it) or :class:`movi.MoviError` (a file that
cannot be read or written, a point that failed, naming it).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import polars as pl

from . import _movi
from ._run import config_args


def _day(v) -> str:
    if isinstance(v, (_dt.date, _dt.datetime)):
        return v.strftime("%Y-%m-%d")
    return str(v)


def _window(name, w):
    if w is None:
        return None
    try:
        first, last = w
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected (first day, last day), got {w!r}") from None
    return (_day(first), _day(last))


def _rules(rules):
    if rules is None:
        return None
    if isinstance(rules, Mapping):
        # As a TOML document (the format the CLI's --rules file has).
        return ("toml", _movi.dict_to_toml(json.dumps(dict(rules))))
    if isinstance(rules, (str, os.PathLike)):
        return ("path", os.fspath(rules))
    raise TypeError(f"rules: expected a dict or a TOML path, got {type(rules).__name__}")


def prepare(
    trips: str | os.PathLike | Iterable[str | os.PathLike],
    zones: str | os.PathLike,
    out: str | os.PathLike,
    *,
    network: str | os.PathLike | None = None,
    cells: str | float = "paper",
    test: tuple | None = None,
    train: tuple | None = None,
    rules: dict | str | os.PathLike | None = None,
    seed: int = 1,
    name: str | None = None,
    region_cells: int = 5,
    cache: str | os.PathLike | None = None,
    force: bool = False,
) -> dict:
    """Prepares a real-data scenario directory, as ``movi prepare``; returns its report.

    trips: TLC trip files (CSV or Parquet, yellow or green); zones: the taxi zones
    (GeoJSON, shapefile or the TLC's zip); network: an OSM PBF or ``X.nodes.csv`` (None: a
    straight-line scenario). cells: ``"paper"`` or a side in metres. test / train:
    ``(first day, last day)`` inclusive (``"YYYY-MM-DD"`` or dates; days run 4 a.m. to 4
    a.m.). rules: cleaning rules as a dict or TOML file. The other arguments are the
    CLI's flags of the same names. Returns ``prepare_report.json`` as a dict (rows read,
    drops per rule, requests, network, zones, grid).
    """
    if isinstance(trips, (str, os.PathLike)):
        trips = [trips]
    report = _movi.prepare(
        [os.fspath(t) for t in trips],
        os.fspath(zones),
        os.fspath(out),
        network=None if network is None else os.fspath(network),
        cells=str(cells),
        test=_window("test", test),
        train=_window("train", train),
        rules=_rules(rules),
        seed=seed,
        name=name,
        region_cells=region_cells,
        cache=None if cache is None else os.fspath(cache),
        force=force,
    )
    return json.loads(report)


@dataclass
class SweepResult:
    """A finished sweep: its directory, what ran, and every point's summary row."""

    out: Path
    points: list[Path]
    ran: int
    skipped: int
    summary: pl.DataFrame
    notes: list[str] = field(default_factory=list)


def _axes(set_) -> list[str]:
    if set_ is None:
        return []
    if isinstance(set_, Mapping):
        axes = []
        for name, values in set_.items():
            if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
                values = [values]
            axes.append(f"{name}=" + ",".join(_literal(v) for v in values))
        return axes
    return [str(a) for a in set_]


def _literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (_dt.date, _dt.datetime)):
        return v.strftime("%Y-%m-%d")
    return str(v)


def sweep(
    config=None,
    *,
    out: str | os.PathLike,
    set: Mapping[str, Sequence] | Iterable[str] | None = None,  # noqa: A002 (the CLI's --set)
    policy: str | Iterable[str] = "none",
    seeds: int = 1,
    scenario: str | os.PathLike | None = None,
    jobs: int | None = None,
) -> SweepResult:
    """Runs a parameter sweep, as ``movi sweep``, into the hive-partitioned ``out``.

    config: the base configuration (as :func:`movi.run`). set: the axes, ``{"lambda":
    [10, 20], "horizon": [1, 2]}`` or the CLI's strings ``["lambda=10,20"]`` (a config key
    or a short name: lambda, horizon, cycle, fleet, demand_scale, day). policy: one name or
    several (``"none,rhc"`` or a list). seeds: 1..=N for every combination. Points already
    complete in ``out`` are skipped. Returns every point's ``summary.parquet`` read with
    the hive columns (``policy``, the axes, ``seed``), in point order.
    """
    kind, text = config_args(config)
    if isinstance(policy, str):
        policy = [p.strip() for p in policy.split(",") if p.strip()]
    ran, skipped, notes, dirs = _movi.sweep(
        kind,
        text,
        os.fspath(out),
        _axes(set),
        list(policy),
        seeds=seeds,
        scenario=None if scenario is None else os.fspath(scenario),
        jobs=jobs,
    )
    out = Path(out)
    frames = []
    for rel in dirs:
        parts = dict(p.split("=", 1) for p in Path(rel).parts)
        df = pl.read_parquet(out / rel / "summary.parquet")
        frames.append(
            df.with_columns(
                pl.lit(rel).alias("point"),
                *(pl.lit(v).alias(f"point_{k}") for k, v in parts.items()),
            )
        )
    summary = pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()
    return SweepResult(
        out=out,
        points=[Path(d) for d in dirs],
        ran=ran,
        skipped=skipped,
        summary=summary,
        notes=notes,
    )
