#!/usr/bin/env python3
"""The MOVI paper's figures from movi's Parquet outputs (Polars + matplotlib, headless).

Usage:
    python3 analysis/figures.py SWEEP_DIR --out FIG_DIR [--run DIR ...] [--training FILE ...]

SWEEP_DIR is a `movi sweep --out` directory (`policy=rhc/lambda=20/horizon=3/seed=1/...`).
Every point is read file by file (hive partitioning off): `policy`, `lambda`, `horizon` and
`seed` come from summary.parquet itself, because they are also hive keys and `none` points
carry a `lambda=` directory while their summary `lambda` is null. The other `key=value`
path segments (`fleet=...`, `sim_duration_min=...`) are kept as the point's "setting".
Points whose manifest.json is not `"complete": true` are skipped. `--run DIR` adds single
`movi run --out` directories (labelled by directory name and policy) to the time-based
figures 2-4. Means carry 95 % confidence intervals over seeds (Student's t; none with one seed).

Figures (each skipped, with the reason printed, when the data are missing):
1. metrics_vs_lambda.png (the paper's RHC and DQN λ figures): reject rate, mean wait,
   idle cruising per accepted request and mean utilisation against λ, from
   summary.parquet; one line per policy and horizon T
   (and setting) for every policy run at more than one λ (RHC, DQN), mean ± CI over
   seeds; `none` as a horizontal dashed reference (its runs at several λ are identical,
   so it is counted once per seed).
2. per_day.png (the paper's week summary): reject rate, mean wait and idle cruising per
   accepted request per day of multi-day runs (`--days 7`: summary.parquet covers the
   whole run only), from timeseries.parquet. A day is 24 h from the run's start
   (`bin_start_s // 86400`), i.e. the paper's 4 a.m.-to-4 a.m. day with the default
   `sim.start`, labelled by its date; only `in_window` bins count. Per-day reject rate =
   Σ rejected / Σ requests; wait = Σ (bin mean wait × bin accepted) / Σ accepted; idle
   cruising = Σ idle_cruising_s / Σ accepted (requests are counted in the bin they were
   made in, cruising in the bin it was driven in, as in timeseries.parquet).
3. through_day.png (the paper's Tuesday figure): the same three metrics per hour of the
   day (timeseries bins summed by clock hour over every day of a run, then mean ± CI over
   seeds), x from 4 a.m. For one weekday, run or sweep that day alone.
4. utilisation_through_day.png (the paper's "utilisation rates vs. time", mean and min
   over vehicles). Left: the mean utilisation per hour of day = the fleet's occupied
   share (`occupied` / (idle + dispatched + en_route + occupied)) at the end of each
   timeseries bin, averaged over the hour's bins and the run's days. The minimum over
   vehicles cannot come from timeseries.parquet (counts only) nor vehicles.parquet
   (whole-window totals), so it is derived from requests.parquet: a vehicle is occupied
   from a request's `pickup_s` to its `dropoff_s` (the run's end if null), clipped to the
   window; over the whole window these intervals give vehicles.parquet's `occupied_s`
   exactly. Middle: per hour, the minimum over all `fleet_size` vehicles of the hour's
   occupied seconds / the hour's window seconds (0 as soon as one vehicle carried nobody
   that hour, so it is mostly 0 for a large fleet), averaged over the run's days. Right:
   cumulative utilisation from the warm-up's end to the end of each hour, mean (solid)
   and minimum over vehicles (dashed) against days since the run's start; its last
   points are summary.parquet's `utilisation_mean` and `utilisation_min`. All mean ± CI
   over seeds. Without requests.parquet (`output.requests = false`) the minimum panels
   say so.
5. training_curves.png (the paper's learning curves): DQN training logs given with
   `--training` (Parquet with `step` i64, `loss`, `mean_max_q`, `epsilon`, `alpha` f64):
   loss (log scale when positive, with a running mean), mean max-Q, ε and α against the
   step, one line per file named by its stem. A named file that is unreadable or lacks a
   column is an error.

In the time-based figures every (policy, λ, T, setting) variant is a line; when there are
more than MAX_LINES of them, each policy keeps one: the λ the paper reports (RHC 20, DQN
and DQN* 10; otherwise the median λ), T = 3 if run (otherwise the largest) and the first
setting; the choice is printed. The PNGs written are printed and listed in
FIG_DIR/figures.txt (tests/python/check_figures.py checks them).
"""

import argparse
import json
import math
import sys
from datetime import timedelta
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import polars as pl  # noqa: E402

MAX_LINES = 6
PAPER_LAMBDA = {"rhc": 20.0, "dqn": 10.0, "dqn-star": 10.0}
RESERVED_KEYS = {"policy", "lambda", "horizon", "seed"}
# Two-sided 95 % Student's t quantiles by degrees of freedom (no scipy needed).
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201,
        2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074,
        2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]
SUMMARY_METRICS = [  # column, axis label, scale
    ("reject_rate", "reject rate (%)", 100.0),
    ("mean_wait_s", "mean wait (min)", 1 / 60),
    ("idle_cruising_s_per_accepted", "idle cruising / accepted (min)", 1 / 60),
    ("utilisation_mean", "mean utilisation (%)", 100.0),
]
TIME_METRICS = SUMMARY_METRICS[:3]


def t975(df: int) -> float:
    if df <= 0:
        return 0.0
    if df <= len(T975):
        return T975[df - 1]
    return 2.021 if df <= 40 else 2.000 if df <= 60 else 1.980 if df <= 120 else 1.960


def summarise(df: pl.DataFrame, by: list[str], cols: list[str]) -> pl.DataFrame:
    """Per group: each column's mean and 95 % CI half-width over its rows (0 for one row)."""
    agg = df.group_by(by).agg([e for c in cols for e in (
        pl.col(c).mean(), pl.col(c).std().alias(c + "_sd"),
        pl.col(c).drop_nulls().len().alias(c + "_n"))])
    return agg.with_columns([
        (pl.col(c + "_sd") / pl.col(c + "_n").sqrt()
         * pl.col(c + "_n").map_elements(lambda n: t975(n - 1), return_dtype=pl.Float64))
        .fill_null(0.0).fill_nan(0.0).alias(c + "_ci") for c in cols]).sort(by)


# ---------------------------------------------------------------- loading


def complete(run_dir: Path) -> bool:
    m = run_dir / "manifest.json"
    try:
        return json.loads(m.read_text()).get("complete") is True
    except (OSError, ValueError):
        return False


def read_point(run_dir: Path, setting: str, source: str) -> dict:
    s = pl.read_parquet(run_dir / "summary.parquet").row(0, named=True)
    lam, horizon = s.get("lambda"), s.get("horizon")
    label = s["policy"]
    if lam is not None:
        label += f" λ={lam:g}"
    if horizon is not None:
        label += f" T={horizon}"
    if setting:
        label += f" [{setting}]"
    if source == "run":  # a --run directory: its name first
        label = f"{run_dir.name}: {label}"
    return {"run_dir": str(run_dir), "source": source, "policy": s["policy"],
            "lambda": lam, "horizon": horizon, "seed": s["seed"], "setting": setting,
            "variant": label, "fleet_size": s["fleet_size"], "start": s["start"],
            "duration_min": s["duration_min"], "warmup_min": s["warmup_min"],
            **{c: s[c] for c, _, _ in SUMMARY_METRICS}}


def load_sweep(sweep_dir: Path) -> pl.DataFrame:
    files = sorted(sweep_dir.rglob("summary.parquet"))
    if not files:
        sys.exit(f"figures.py: no summary.parquet under {sweep_dir} (not a movi sweep directory?)")
    keyed, skipped = [], 0
    for f in files:
        if not complete(f.parent):
            skipped += 1
            continue
        parts = [p.split("=", 1) for p in f.parent.relative_to(sweep_dir).parts if "=" in p]
        keyed.append((f.parent, {k: v for k, v in parts if k not in RESERVED_KEYS}))
    if skipped:
        print(f"note: {skipped} point(s) without a complete manifest skipped")
    if not keyed:
        sys.exit(f"figures.py: no complete point under {sweep_dir}")
    # Settings shown in labels: the path keys that take more than one value in the sweep.
    varying = sorted({k for _, kv in keyed for k in kv
                      if len({d.get(k) for _, d in keyed}) > 1})
    rows = [read_point(d, ",".join(f"{k}={kv.get(k)}" for k in varying), "sweep")
            for d, kv in keyed]
    return pl.DataFrame(rows, infer_schema_length=None)


def load_runs(dirs: list[str]) -> pl.DataFrame | None:
    rows = []
    for d in dirs:
        p = Path(d)
        if not (p / "summary.parquet").is_file():
            sys.exit(f"figures.py: --run {d}: no summary.parquet")
        rows.append(read_point(p, "", "run"))
    return pl.DataFrame(rows, infer_schema_length=None) if rows else None


def choose_variants(points: pl.DataFrame) -> pl.DataFrame:
    """Keep every variant if there are few, otherwise one per policy (see the docstring)."""
    # `none` at several λ or T is one run per seed: count it once.
    points = pl.concat([points.filter(pl.col("source") == "sweep")
                        .unique(["variant", "seed"], keep="first", maintain_order=True),
                        points.filter(pl.col("source") == "run")], how="diagonal_relaxed")
    sweep = points.filter(pl.col("source") == "sweep")
    variants = sweep.select("policy", "lambda", "horizon", "setting", "variant").unique()
    if variants.height + points.filter(pl.col("source") == "run").height <= MAX_LINES:
        return points
    keep = []
    for (policy,), g in variants.group_by("policy", maintain_order=True):
        lams = sorted(x for x in g["lambda"].to_list() if x is not None)
        target = PAPER_LAMBDA.get(policy, lams[len(lams) // 2] if lams else None)
        hs = [h for h in g["horizon"].to_list() if h is not None]
        h_target = 3 if 3 in hs else max(hs) if hs else None
        g = g.sort(by=[(pl.col("lambda") - (target or 0)).abs(),
                       (pl.col("horizon") - (h_target or 0)).abs(), "setting"],
                   nulls_last=True)
        keep.append(g["variant"][0])
    print(f"note: {variants.height} sweep variants; time-based figures show {keep}")
    return points.filter((pl.col("source") == "run") | pl.col("variant").is_in(keep))


# ---------------------------------------------------------------- per-run aggregates


def timeseries_by(run_dir: str, key: pl.Expr) -> pl.DataFrame:
    """Window bins of one run summed by `key`: the three metrics and occupied share."""
    ts = pl.scan_parquet(Path(run_dir) / "timeseries.parquet").filter(pl.col("in_window"))
    fleet = pl.col("idle") + pl.col("dispatched") + pl.col("en_route") + pl.col("occupied")
    return (ts.with_columns(k=key, wsum=pl.col("mean_wait_s").fill_null(0) * pl.col("accepted"),
                            occ=pl.col("occupied") / fleet)
            .group_by("k")
            .agg(req=pl.col("requests").sum(), rej=pl.col("rejected").sum(),
                 acc=pl.col("accepted").sum(), wsum=pl.col("wsum").sum(),
                 cruise=pl.col("idle_cruising_s").sum(), occ=pl.col("occ").mean())
            .with_columns(reject_rate=pl.col("rej") / pl.col("req"),
                          mean_wait_s=pl.col("wsum") / pl.col("acc"),
                          idle_cruising_s_per_accepted=pl.col("cruise") / pl.col("acc"),
                          utilisation_mean=pl.col("occ"))
            .with_columns(pl.selectors.float().fill_nan(None))
            .sort("k").collect())


def utilisation_from_requests(p: dict) -> tuple[pl.DataFrame, pl.DataFrame] | None:
    """Per hour k of the run: the minimum over vehicles of the hour's occupied share, and
    the mean and minimum over vehicles of the utilisation from the window's start to the
    end of hour k (cumulative; the last equals summary.parquet's utilisation_mean/min)."""
    f = Path(p["run_dir"]) / "requests.parquet"
    if not f.is_file():
        return None
    warm, end, fleet = p["warmup_min"] * 60.0, p["duration_min"] * 60.0, p["fleet_size"]
    occ = (pl.scan_parquet(f).filter(pl.col("pickup_s").is_not_null())
           .select("vehicle_id", a=pl.col("pickup_s").clip(lower_bound=warm),
                   b=pl.col("dropoff_s").fill_null(end).clip(upper_bound=end))
           .filter(pl.col("b") > pl.col("a"))
           .with_columns(k=pl.int_ranges((pl.col("a") // 3600).cast(pl.Int64),
                                         (pl.col("b") // 3600).cast(pl.Int64) + 1))
           .explode("k")
           .with_columns(s=pl.min_horizontal("b", (pl.col("k") + 1) * 3600.0)
                         - pl.max_horizontal("a", pl.col("k") * 3600.0))
           .filter(pl.col("s") > 0)
           .group_by("k", "vehicle_id").agg(pl.col("s").sum())
           .collect())
    hours = pl.DataFrame({"k": list(range(int(warm // 3600), math.ceil(end / 3600)))},
                         schema={"k": pl.Int64})
    hours = (hours.with_columns(length=pl.min_horizontal(pl.lit(end), (pl.col("k") + 1) * 3600.0)
                                - pl.max_horizontal(pl.lit(warm), pl.col("k") * 3600.0))
             .filter(pl.col("length") > 0)
             .with_columns(elapsed=pl.col("length").cum_sum()))
    # Every vehicle × every hour (vehicles that carried nobody count with 0).
    grid = (pl.DataFrame({"vehicle_id": list(range(fleet))}, schema={"vehicle_id": pl.UInt32})
            .join(hours.select("k"), how="cross")
            .join(occ.with_columns(pl.col("vehicle_id").cast(pl.UInt32)),
                  on=["vehicle_id", "k"], how="left")
            .with_columns(pl.col("s").fill_null(0.0))
            .sort("vehicle_id", "k")
            .with_columns(cum=pl.col("s").cum_sum().over("vehicle_id")))
    per_hour = (grid.group_by("k").agg(smin=pl.col("s").min(), cmin=pl.col("cum").min(),
                                       cmean=pl.col("cum").mean())
                .join(hours, on="k").sort("k"))
    hourly = per_hour.select("k", utilisation_min=pl.col("smin") / pl.col("length"))
    cumulative = per_hour.select(x=(pl.col("k") + 1) * 3600.0 / 86400.0,
                                 cum_mean=pl.col("cmean") / pl.col("elapsed"),
                                 cum_min=pl.col("cmin") / pl.col("elapsed"))
    return hourly, cumulative


def over_seeds(frames: list[pl.DataFrame], cols: list[str]) -> pl.DataFrame:
    """Stack per-run frames (variant, seed, x, cols) and take mean ± CI over seeds."""
    return summarise(pl.concat(frames, how="diagonal_relaxed"), ["variant", "x"], cols)


# ---------------------------------------------------------------- figures


def save(fig, out: Path, name: str, written: list[Path]) -> None:
    path = out / name
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)


def fig_lambda(points: pl.DataFrame, out: Path, written: list[Path]) -> None:
    sweep = points.filter(pl.col("source") == "sweep")
    nlam = (sweep.filter(pl.col("lambda").is_not_null())
            .group_by("policy").agg(n=pl.col("lambda").n_unique()).filter(pl.col("n") > 1))
    if nlam.height == 0:
        print("skip metrics_vs_lambda.png: no policy was run at more than one λ")
        return
    pol = sweep.filter(pl.col("policy").is_in(nlam["policy"].implode()))
    cols = [c for c, _, _ in SUMMARY_METRICS]
    lines = (pol.with_columns(line=pl.format("{} T={}", "policy", "horizon")
                              + pl.when(pl.col("setting") != "")
                              .then(pl.format(" [{}]", "setting")).otherwise(pl.lit("")))
             .pipe(summarise, ["line", "lambda"], cols))
    ref = summarise(sweep.filter(pl.col("policy") == "none").unique(["setting", "seed"]),
                    ["setting"], cols)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, (c, label, k) in zip(axes.flat, SUMMARY_METRICS):
        for (line,), g in lines.group_by("line", maintain_order=True):
            ax.errorbar(g["lambda"], g[c] * k, yerr=g[c + "_ci"] * k, marker="o",
                        capsize=3, label=line)
        for r in ref.iter_rows(named=True):
            ax.axhline(r[c] * k, color="grey", ls="--",
                       label="none" + (f" [{r['setting']}]" if r["setting"] else ""))
            if r[c + "_ci"] > 0:
                ax.axhspan((r[c] - r[c + "_ci"]) * k, (r[c] + r[c + "_ci"]) * k,
                           color="grey", alpha=0.15)
        ax.set_xlabel("λ (reject penalty)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Metrics against λ (mean ± 95 % CI over seeds)")
    save(fig, out, "metrics_vs_lambda.png", written)


def fig_per_day(points: pl.DataFrame, out: Path, written: list[Path]) -> None:
    frames, labels = [], {}
    for p in points.iter_rows(named=True):
        d = timeseries_by(p["run_dir"], pl.col("bin_start_s") // 86400)
        if d.height > 1:
            frames.append(d.rename({"k": "x"}).with_columns(variant=pl.lit(p["variant"])))
            for day in d["k"].to_list():
                labels.setdefault(day, (p["start"] + timedelta(days=day))
                                  .strftime("%a %d %b"))
    if not frames:
        print("skip per_day.png: no run covers more than one day (use --days N)")
        return
    cols = [c for c, _, _ in TIME_METRICS]
    agg = over_seeds(frames, cols)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (c, label, k) in zip(axes, TIME_METRICS):
        for (v,), g in agg.group_by("variant", maintain_order=True):
            ax.errorbar(g["x"], g[c] * k, yerr=g[c + "_ci"] * k, marker="o", capsize=3, label=v)
        days = sorted(labels)
        ax.set_xticks(days, [labels[d] for d in days], rotation=30, ha="right")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Per day (24 h from the run's start; mean ± 95 % CI over seeds)")
    save(fig, out, "per_day.png", written)


def hour_axis(ax) -> None:
    ax.set_xticks(range(0, 24, 3), [f"{(4 + h) % 24:02d}" for h in range(0, 24, 3)])
    ax.set_xlabel("hour of day")
    ax.set_xlim(-0.5, 23.5)
    ax.grid(alpha=0.3)


def band(ax, g: pl.DataFrame, c: str, k: float, **kw) -> str:
    x, y, h = g["x"].to_numpy(), (g[c] * k).to_numpy(), (g[c + "_ci"] * k).to_numpy()
    (line,) = ax.plot(x, y, marker=".", **kw)
    # Every metric here is non-negative: the band is clipped at 0 (small n gives wide CIs).
    ax.fill_between(x, (y - h).clip(min=0), y + h, color=line.get_color(), alpha=0.2)
    return line.get_color()


def clock_x(p: dict) -> pl.Expr:
    """Run hour k → hours since 4 a.m. of the clock hour it falls in."""
    h0 = p["start"].hour
    return ((pl.col("k") + h0 - 4) % 24).alias("x")


def fig_through_day(points: pl.DataFrame, out: Path, written: list[Path]) -> None:
    frames = []
    for p in points.iter_rows(named=True):
        d = timeseries_by(p["run_dir"], pl.col("time").dt.hour().cast(pl.Int64))
        frames.append(d.with_columns(x=(pl.col("k") - 4) % 24, variant=pl.lit(p["variant"])))
    cols = [c for c, _, _ in TIME_METRICS]
    agg = over_seeds(frames, cols)
    if agg["x"].n_unique() < 2:
        print("skip through_day.png: the runs cover less than two hours after the warm-up")
        return
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, (c, label, k) in zip(axes, TIME_METRICS):
        for (v,), g in agg.group_by("variant", maintain_order=True):
            band(ax, g, c, k, label=v)
        ax.set_ylabel(label)
        hour_axis(ax)
    axes[0].legend(fontsize=8)
    fig.suptitle("Through the day, hourly (summed over a run's days; mean ± 95 % CI over seeds)")
    save(fig, out, "through_day.png", written)


def fig_utilisation(points: pl.DataFrame, out: Path, written: list[Path]) -> None:
    means, mins, cums, missing = [], [], [], []
    for p in points.iter_rows(named=True):
        d = timeseries_by(p["run_dir"], pl.col("time").dt.hour().cast(pl.Int64))
        means.append(d.with_columns(x=(pl.col("k") - 4) % 24, variant=pl.lit(p["variant"])))
        u = utilisation_from_requests(p)
        if u is None:
            missing.append(p["variant"])
            continue
        hourly, cumulative = u
        # Average over the run's days per clock hour, then over seeds below.
        mins.append(hourly.with_columns(clock_x(p)).group_by("x")
                    .agg(pl.col("utilisation_min").mean())
                    .with_columns(variant=pl.lit(p["variant"])))
        cums.append(cumulative.with_columns(variant=pl.lit(p["variant"])))
    if missing:
        print(f"note: no requests.parquet, no minimum utilisation for {sorted(set(missing))}")
    mean_agg = over_seeds(means, ["utilisation_mean"])
    if mean_agg["x"].n_unique() < 2:
        print("skip utilisation_through_day.png: less than two hours after the warm-up")
        return
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4.5))
    for (v,), g in mean_agg.group_by("variant", maintain_order=True):
        band(a, g, "utilisation_mean", 100.0, label=v)
    a.set_ylabel("mean utilisation: occupied share of the fleet (%)")
    hour_axis(a)
    a.legend(fontsize=8)
    if mins:
        for (v,), g in over_seeds(mins, ["utilisation_min"]).group_by("variant",
                                                                     maintain_order=True):
            band(b, g, "utilisation_min", 100.0, label=v)
        cum = over_seeds(cums, ["cum_mean", "cum_min"])
        for (v,), g in cum.group_by("variant", maintain_order=True):
            colour = band(c, g, "cum_mean", 100.0, label=f"{v}: mean")
            band(c, g, "cum_min", 100.0, ls="--", color=colour, label=f"{v}: min (dashed)")
        c.legend(fontsize=7)
    else:
        for ax in (b, c):
            ax.text(0.5, 0.5, "no requests.parquet:\nminimum over vehicles unavailable",
                    ha="center", va="center", transform=ax.transAxes)
    b.set_ylabel("minimum over vehicles of the hour's utilisation (%)")
    hour_axis(b)
    c.set_xlabel("days since the run's start")
    c.set_ylabel("utilisation since the warm-up (%)")
    c.grid(alpha=0.3)
    fig.suptitle("Utilisation: per hour of day (mean from timeseries, minimum from requests) "
                 "and cumulative over the run")
    save(fig, out, "utilisation_through_day.png", written)


TRAINING_COLS = ["step", "loss", "mean_max_q", "epsilon", "alpha"]


def load_training(files: list[str]) -> list[tuple[str, pl.DataFrame]]:
    logs = []
    for f in files:
        # A file that was named but cannot be used is an error, not a silent gap.
        try:
            df = pl.read_parquet(f)
        except Exception as e:  # noqa: BLE001 - any unreadable file
            sys.exit(f"figures.py: --training {f}: unreadable: {e}")
        lacking = [c for c in TRAINING_COLS if c not in df.columns]
        if lacking or df.height == 0:
            sys.exit(f"figures.py: --training {f}: "
                     f"{f'lacks columns {lacking}' if lacking else 'no rows'}")
        logs.append((Path(f).stem, df.sort("step")))
    return logs


def fig_training(logs: list[tuple[str, pl.DataFrame]], out: Path, written: list[Path]) -> None:
    if not logs:
        print("skip training_curves.png: no --training file given")
        return
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    panels = [("loss", "loss"), ("mean_max_q", "mean max Q"),
              ("epsilon", "ε (exploration)"), ("alpha", "α (share of vehicles moved)")]
    for ax, (c, label) in zip(axes.flat, panels):
        for name, df in logs:
            if c == "loss":
                w = max(1, df.height // 50)
                (ln,) = ax.plot(df["step"], df[c], alpha=0.3, lw=0.8)
                ax.plot(df["step"], df[c].rolling_mean(w).to_numpy(),
                        color=ln.get_color(), label=f"{name} (running mean of {w})")
                if (df[c].drop_nulls() > 0).all():
                    ax.set_yscale("log")
            else:
                ax.plot(df["step"], df[c], label=name)
        ax.set_xlabel("training step")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("DQN training")
    save(fig, out, "training_curves.png", written)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep_dir", metavar="SWEEP_DIR", help="a `movi sweep --out` directory")
    ap.add_argument("--out", required=True, metavar="FIG_DIR", help="where the PNGs go")
    ap.add_argument("--run", action="extend", nargs="+", default=[], metavar="DIR",
                    help="`movi run --out` directories added to the time-based figures")
    ap.add_argument("--training", action="extend", nargs="+", default=[], metavar="FILE",
                    help="DQN training logs (Parquet: step, loss, mean_max_q, epsilon, alpha)")
    args = ap.parse_args()
    sweep_dir = Path(args.sweep_dir)
    if not sweep_dir.is_dir():
        sys.exit(f"figures.py: {sweep_dir} is not a directory")
    points = load_sweep(sweep_dir)
    runs = load_runs(args.run)
    logs = load_training(args.training)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{points.height} sweep points ({', '.join(sorted(set(points['policy'])))}), "
          f"{len(args.run)} extra run(s)")
    written: list[Path] = []
    fig_lambda(points, out, written)
    timed = choose_variants(points if runs is None
                            else pl.concat([points, runs], how="diagonal_relaxed"))
    fig_per_day(timed, out, written)
    fig_through_day(timed, out, written)
    fig_utilisation(timed, out, written)
    fig_training(logs, out, written)
    (out / "figures.txt").write_text("".join(f"{p.name}\n" for p in written))
    print("wrote:")
    for p in written:
        print(f"  {p}")


if __name__ == "__main__":
    main()
