"""Reads a movi run directory with Polars and pandas, as users do, and checks that the
tables agree with the manifest and with each other. Usage: check_outputs.py RUN_DIR"""

import json
import sys
from pathlib import Path

import pandas as pd
import polars as pl


def main(run_dir: str) -> None:
    d = Path(run_dir)
    manifest = json.loads((d / "manifest.json").read_text())
    assert manifest["complete"] is True, "manifest not complete"
    rows = {o["file"]: o["rows"] for o in manifest["outputs"]}
    for file, n in rows.items():
        df = pl.read_parquet(d / file)
        assert df.height == n, f"{file}: {df.height} rows, manifest says {n}"
        pdf = pd.read_parquet(d / file, dtype_backend="pyarrow")
        assert len(pdf) == n, f"{file}: pandas read {len(pdf)} rows"
    expected_types = {
        "summary.parquet": {"seed": pl.UInt64, "reject_rate": pl.Float64, "lambda": pl.Float64,
                            "start": pl.Datetime("ms"), "policy": pl.String},
        "requests.parquet": {"request_id": pl.UInt64, "request_time": pl.Datetime("ms"),
                             "vehicle_id": pl.UInt32, "wait_s": pl.Float64, "status": pl.String,
                             "in_window": pl.Boolean},
        "vehicles.parquet": {"vehicle_id": pl.UInt32, "utilisation": pl.Float64, "trips": pl.UInt64},
        "timeseries.parquet": {"time": pl.Datetime("ms"), "idle": pl.UInt32, "mean_wait_s": pl.Float64},
    }
    for file, types in expected_types.items():
        schema = pl.read_parquet_schema(d / file)
        for col, t in types.items():
            assert schema[col] == t, f"{file}.{col}: {schema[col]} != {t}"
    # pandas keeps nullable ints as ints with the pyarrow backend.
    pdf = pd.read_parquet(d / "requests.parquet", dtype_backend="pyarrow")
    assert str(pdf["vehicle_id"].dtype) == "uint32[pyarrow]", pdf["vehicle_id"].dtype
    summary = pl.read_parquet(d / "summary.parquet").row(0, named=True)
    requests = pl.read_parquet(d / "requests.parquet")
    window = requests.filter(pl.col("in_window"))
    assert summary["requests"] == window.height
    assert summary["rejected"] == window.filter(pl.col("status") == "rejected").height
    mean_wait = window.filter(pl.col("status") == "accepted")["wait_s"].mean()
    assert abs(mean_wait - summary["mean_wait_s"]) < 1e-6, (mean_wait, summary["mean_wait_s"])
    assert requests["request_id"].n_unique() == requests.height
    vehicles = pl.read_parquet(d / "vehicles.parquet")
    assert abs(vehicles["utilisation"].mean() - summary["utilisation_mean"]) < 1e-9
    ts = pl.read_parquet(d / "timeseries.parquet")
    assert ts["requests"].sum() == requests.height
    assert ts.schema["time"] == pl.Datetime("ms")
    print(
        f"python check: {d}: {requests.height} requests, reject rate "
        f"{summary['reject_rate']:.4f}, tables agree (polars {pl.__version__}, pandas {pd.__version__})"
    )


if __name__ == "__main__":
    main(sys.argv[1])
