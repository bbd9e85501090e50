"""movi.run against the CLI, configs, errors and Python policies."""

import json
import subprocess
import tomllib

import numpy as np
import polars as pl
import pytest

import movi
from conftest import small_config


def test_default_config_is_the_documented_one():
    d = movi.default_config()
    assert d["fleet"]["size"] == 800
    assert d["dispatch"]["policy"] == "none"
    with open(__import__("conftest").ROOT / "assets/default.toml", "rb") as f:
        assert tomllib.load(f) == d


def test_run_summary_is_byte_identical_to_the_cli(tmp_path, movi_bin, config):
    config["dispatch"] = {"policy": "rhc"}
    path = tmp_path / "config.toml"
    res = movi.run(config, out=tmp_path / "py")
    # The same configuration through the CLI, as a TOML file.
    path.write_text(movi._movi.resolve_config("json", json.dumps(config), None))
    subprocess.run(
        [movi_bin, "run", "--quiet", "--config", str(path), "--out", str(tmp_path / "cli")],
        check=True,
    )
    for table in ["summary", "timeseries", "requests", "vehicles"]:
        a = (tmp_path / "py" / f"{table}.parquet").read_bytes()
        b = (tmp_path / "cli" / f"{table}.parquet").read_bytes()
        assert a == b, table
    cli = pl.read_parquet(tmp_path / "cli" / "summary.parquet")
    assert res.summary.equals(cli)
    assert res.manifest["policy"] == "rhc"
    assert res.manifest["complete"] is True
    assert res.requests.height > 0 and res.vehicles.height == 80


def test_config_as_toml_string_and_seed():
    a = movi.run('seed = 3\n[fleet]\nsize = 30\n[sim]\nduration_min = 60\n')
    b = movi.run({"fleet": {"size": 30}, "sim": {"duration_min": 60}}, seed=3)
    assert a.summary.equals(b.summary)
    assert a.manifest["seed"] == 3


def test_unknown_key_is_a_config_error_naming_the_field():
    with pytest.raises(movi.ConfigError, match="flete"):
        movi.run({"flete": {"size": 3}})
    with pytest.raises(ValueError, match="sizee"):
        movi.run({"fleet": {"sizee": 3}})


def test_bad_value_is_a_config_error():
    with pytest.raises(movi.ConfigError, match="step_s"):
        movi.run({"sim": {"step_s": 0}})
    with pytest.raises(movi.ConfigError, match="unknown policy"):
        movi.run({"dispatch": {"policy": "nope"}})


def test_missing_config_file_is_an_error(tmp_path):
    with pytest.raises(movi.ConfigError):
        movi.run(str(tmp_path / "absent.toml"))


class OnePoint:
    """Sends every idle vehicle to one point, and one order for a vehicle that does not exist."""

    cycle_min = 15

    def __init__(self):
        self.calls = 0
        self.sent = 0

    def decide(self, obs):
        self.calls += 1
        v = obs["vehicles"]
        idle = v["id"][v["state"] == 0]
        x, y = float(obs["cell_x"].mean()), float(obs["cell_y"].mean())
        self.sent += len(idle)
        return [(int(i), x, y) for i in idle] + [(10**6, x, y), (0, float("nan"), y)]


def test_python_policy_sending_everyone_to_one_point_is_counted(config):
    p = OnePoint()
    res = movi.run(config, policy=p)
    s = res.summary.row(0, named=True)
    assert res.manifest["policy"] == "python:test_run.OnePoint"
    assert s["policy"] == "python:test_run.OnePoint"
    # Decisions every 15 min over the 2 h after the warm-up.
    assert p.calls == 120 // 15
    # Every unknown id and NaN target is dropped and counted; the rest are carried out
    # unless a vehicle was already at the point.
    assert s["invalid_commands"] == 2 * p.calls
    assert 0 < s["dispatches"] <= p.sent


def test_python_policy_exception_is_raised_as_is(config):
    class Broken:
        def decide(self, obs):
            raise KeyError("boom")

    with pytest.raises(KeyError, match="boom"):
        movi.run(config, policy=Broken())


def test_python_policy_bad_return_is_a_value_error(config):
    class Bad:
        def decide(self, obs):
            return [("a", 1)]

    with pytest.raises(ValueError, match="expected \\(vehicle, x, y\\)"):
        movi.run(config, policy=Bad())
