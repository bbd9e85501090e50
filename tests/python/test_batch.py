"""movi.prepare and movi.sweep against the CLI's movi prepare and movi sweep, and the λ a
DQN run adopts from its network."""

import json
import os
import subprocess
from pathlib import Path

import polars as pl
import pytest

import movi
from conftest import ROOT, small_config

DATA = Path(os.environ.get("MOVI_DATA", ROOT.parent / "shared/data/nyc"))
needs_data = pytest.mark.skipif(
    not (DATA / "trips").is_dir(), reason=f"real NYC data not found at {DATA} (MOVI_DATA)"
)
HEAD = DATA / "trips/yellow_tripdata_2016-06.head998.csv"
ZONES = DATA / "zones/taxi_zones.geojson"
SCENARIO_FILES = ["requests.parquet", "history.parquet", "cell_zones.parquet", "zones.json"]


@needs_data
def test_prepare_writes_the_scenario_the_cli_writes(tmp_path, movi_bin):
    report = movi.prepare(
        HEAD, ZONES, tmp_path / "py", test=("2016-06-09", "2016-06-09"), name="head"
    )
    subprocess.run(
        [movi_bin, "prepare", "--trips", str(HEAD), "--zones", str(ZONES),
         "--from", "2016-06-09", "--to", "2016-06-09", "--name", "head",
         "--out", str(tmp_path / "cli")],
        check=True, capture_output=True,
    )
    cli = json.loads((tmp_path / "cli/prepare_report.json").read_text())
    assert report == cli
    assert report["total"]["rows_read"] == 998
    assert report["requests"] > 0
    for f in SCENARIO_FILES:
        a, b = tmp_path / "py" / f, tmp_path / "cli" / f
        if b.exists():
            assert a.read_bytes() == b.read_bytes(), f
    # The scenario runs, from Python too.
    res = movi.run({"fleet": {"size": 16}, "sim": {"start": "2016-06-09T21:00:00",
                    "duration_min": 30, "warmup_min": 0}}, scenario=tmp_path / "py")
    assert res.summary["requests"][0] > 0


@needs_data
def test_prepare_errors_name_the_argument_or_file(tmp_path):
    with pytest.raises(movi.ConfigError, match="cells"):
        movi.prepare(HEAD, ZONES, tmp_path / "a", cells="5")
    with pytest.raises(movi.ConfigError, match="precedes"):
        movi.prepare(HEAD, ZONES, tmp_path / "b", test=("2016-06-12", "2016-06-06"))
    with pytest.raises(movi.ConfigError, match="test.*June"):
        movi.prepare(HEAD, ZONES, tmp_path / "c", test=("2016-06-09", "June"))
    with pytest.raises(movi.MoviError, match="absent.csv"):
        movi.prepare(tmp_path / "absent.csv", ZONES, tmp_path / "d")
    with pytest.raises(movi.ConfigError, match="rules"):
        movi.prepare(HEAD, ZONES, tmp_path / "e", rules={"no_such_rule": 1})


def test_prepare_without_data_is_an_error_naming_the_file(tmp_path):
    with pytest.raises(movi.MoviError, match="zones.geojson"):
        movi.prepare(tmp_path / "t.csv", tmp_path / "zones.geojson", tmp_path / "o")


def sweep_config():
    return small_config(sim={"duration_min": 60, "warmup_min": 30})


def test_sweep_of_two_points_matches_the_cli(tmp_path, movi_bin):
    config = sweep_config()
    res = movi.sweep(config, set={"fleet": [40, 60]}, out=tmp_path / "py", jobs=2)
    assert [str(p) for p in res.points] == [
        "policy=none/fleet=40/seed=1",
        "policy=none/fleet=60/seed=1",
    ]
    assert (res.ran, res.skipped) == (2, 0)
    assert res.summary["fleet_size"].to_list() == [40, 60]
    assert res.summary["point_fleet"].to_list() == ["40", "60"]
    path = tmp_path / "config.toml"
    path.write_text(movi._movi.resolve_config("json", json.dumps(config), None))
    subprocess.run(
        [movi_bin, "sweep", "--quiet", "--config", str(path), "--set", "fleet=40,60",
         "--out", str(tmp_path / "cli")],
        check=True, capture_output=True,
    )
    for p in res.points:
        for table in ["summary", "timeseries", "requests", "vehicles"]:
            a = (tmp_path / "py" / p / f"{table}.parquet").read_bytes()
            b = (tmp_path / "cli" / p / f"{table}.parquet").read_bytes()
            assert a == b, (p, table)
    # Hive-partitioned as the CLI's: one scan reads it whole.
    scan = pl.scan_parquet(tmp_path / "py/**/summary.parquet", hive_partitioning=True).collect()
    assert scan.height == 2
    again = movi.sweep(config, set=["fleet=40,60"], out=tmp_path / "py")
    assert (again.ran, again.skipped) == (0, 2)
    assert again.summary.equals(res.summary)


def test_sweep_errors_name_the_axis_or_policy(tmp_path):
    with pytest.raises(movi.ConfigError, match="NAME=VALUE"):
        movi.sweep(sweep_config(), set=["lambda"], out=tmp_path)
    with pytest.raises(movi.ConfigError, match="dispatch.lambda"):
        movi.sweep(sweep_config(), set={"lambda": [-5]}, out=tmp_path)
    with pytest.raises(movi.ConfigError, match="unknown policy `nope`"):
        movi.sweep(sweep_config(), policy="none,nope", out=tmp_path)
    with pytest.raises(movi.ConfigError, match="seeds"):
        movi.sweep(sweep_config(), seeds=0, out=tmp_path)
    assert not any(tmp_path.iterdir()), "nothing runs when the points do not check"


def dqn_config(**dispatch):
    return small_config(
        sim={"duration_min": 45, "warmup_min": 30}, dispatch={"policy": "dqn", **dispatch}
    )


def test_dqn_run_adopts_its_networks_lambda_as_the_cli(tmp_path, movi_bin):
    # The default λ is 20; the shipped network was trained with 10.
    assert movi.default_config()["dispatch"]["lambda"] == 20.0
    res = movi.run(dqn_config())
    assert res.summary["lambda"][0] == 10.0
    assert any("λ = 10" in n for n in res.notes), res.notes
    # A resolved TOML file spells every field, λ too (explicit): the CLI gets flags.
    subprocess.run(
        [movi_bin, "run", "--quiet", "--policy", "dqn", "--vehicles", "80",
         "--set", "sim.duration_min=45", "--set", "sim.warmup_min=30", "--seed", "7",
         "--set", "synthetic.weekday_requests=4000.0", "--out", str(tmp_path / "cli")],
        check=True, capture_output=True,
    )
    cli = pl.read_parquet(tmp_path / "cli/summary.parquet")
    assert res.summary.equals(cli)


def test_dqn_run_with_another_lambda_is_refused_naming_both():
    with pytest.raises(movi.ConfigError, match="trained with λ = 10.*λ = 20"):
        movi.run(dqn_config(**{"lambda": 20.0}))
    with pytest.raises(movi.ConfigError, match="trained with λ = 10"):
        movi.run('[dispatch]\npolicy = "dqn"\nlambda = 30\n[sim]\nduration_min = 45\n')


def test_dqn_sweep_adopts_the_networks_lambda(tmp_path):
    res = movi.sweep(
        small_config(sim={"duration_min": 40, "warmup_min": 30}),
        policy="dqn",
        out=tmp_path,
    )
    assert res.summary["lambda"].to_list() == [10.0]
    assert any("λ = 10" in n for n in res.notes)


def test_sweep_point_is_the_run_of_its_config(tmp_path):
    """Without the CLI: a sweep point's tables are movi.run's for the point's config."""
    res = movi.sweep(sweep_config(), set={"fleet": [40]}, out=tmp_path / "sw")
    c = sweep_config()
    c["fleet"]["size"] = 40
    c["seed"] = 1  # a sweep's seeds are 1..=N
    movi.run(c, out=tmp_path / "run")
    for table in ["summary", "timeseries", "requests", "vehicles"]:
        a = (tmp_path / "sw" / res.points[0] / f"{table}.parquet").read_bytes()
        b = (tmp_path / "run" / f"{table}.parquet").read_bytes()
        assert a == b, table
