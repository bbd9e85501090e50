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
