#!/usr/bin/env bash
# The MOVI paper's evaluation protocol on the real NYC data (README: "Reproducing the paper").
#
#   assets/experiments/paper-protocol.sh             # prepare, sweep, figures, table
#   PREPARE_ONLY=1 assets/experiments/paper-protocol.sh
#   SMOKE=1 assets/experiments/paper-protocol.sh     # 2 simulated hours, 1 seed: checks the chain
#
# 1. prepare the scenario: test week Mon 2016-06-06 .. Sun 2016-06-12 (each day 4 a.m. to
#    4 a.m.), trained on May 2016, as the paper; the whole service area of the original
#    simulator (no road network: straight-line movement); TLC taxi zones; all six shared
#    months feed the resampler's origin-destination pool;
# 2. sweep none and rhc (λ = 20), then dqn and dqn-star (λ = 10, the paper's DQN value),
#    each day of the week its own simulation (`--set day=...`), 8000 vehicles at full
#    density (the base config assets/experiments/paper-protocol.toml: demand.scale = 500
#    turns the shared 0.2 % samples back into the full trip rate);
# 3. optionally (LAMBDA_SWEEP=1) RHC and DQN over λ on the week's Monday, for the λ figure;
# 4. the figures (analysis/figures.py) and the paper-style table (movi compare, and the
#    changes the paper reports: DQN vs none and vs RHC).
#
# Cost (README, Speed): a full-density day of the whole area takes seconds without
# dispatch and about 20 s with RHC (94 LP solves over 232 zones); a point is a day. Points
# run in parallel (JOBS, default the number of cores).
#
# Environment (all optional):
#   MOVI          the movi command (default: cargo run --release --quiet --)
#   MOVI_DATA     the shared data (default ../shared/data/nyc)
#   SCENARIO      prepared scenario directory (default out/paper-protocol/scenario)
#   SWEEP, FIGS   sweep and figure directories (default out/paper-protocol/{sweep,figures})
#   SEEDS         seeds 1..=N per point (default 3; a seed fixes the resampled demand)
#   JOBS          points run at once
#   DQN_MODEL     a trained Q-network to use (default: the shipped assets/models/dqn-nyc,
#                 which `models.dqn = "auto"` picks on this scenario's grid)
#   DQN_TRAIN     set: train the Q-network here instead (about 30 min of CPU at 20000 steps)
#   DQN_STEPS     training steps when DQN_TRAIN is set (default 20000, the paper's)
#   DQN_EXACT     evaluate the DQN with the exact sequential update (slow) instead of one
#                 whole-map pass per tick
#   DQN_ARGS      extra sweep arguments for the DQN points
#   TRAINING      DQN training log(s) (Parquet) for the training-curve figure
set -euo pipefail
cd "$(dirname "$0")/../.."

read -r -a MOVI_CMD <<< "${MOVI:-cargo run --release --quiet --}"
movi() { "${MOVI_CMD[@]}" "$@"; }
DATA=${MOVI_DATA:-../shared/data/nyc}
CONFIG=assets/experiments/paper-protocol.toml
SCENARIO=${SCENARIO:-out/paper-protocol/scenario}
SWEEP=${SWEEP:-out/paper-protocol/sweep}
FIGS=${FIGS:-out/paper-protocol/figures}
SEEDS=${SEEDS:-3}
read -r -a DQN_EXTRA <<< "${DQN_ARGS:-}"
read -r -a TRAIN_LOGS <<< "${TRAINING:-}"
COMMON=(--config "$CONFIG" --scenario "$SCENARIO" --quiet)
[[ -n "${JOBS:-}" ]] && COMMON+=(--jobs "$JOBS")
if [[ -n "${SMOKE:-}" ]]; then
  # Two simulated hours and one seed, into separate directories (an extra sweep axis).
  SWEEP=${SWEEP}-smoke FIGS=${FIGS}-smoke SEEDS=1
  COMMON+=(--set sim.duration_min=120)
fi
DAYS=${DAYS:-2016-06-06,2016-06-07,2016-06-08,2016-06-09,2016-06-10,2016-06-11,2016-06-12}
[[ -n "${SMOKE:-}" ]] && DAYS=${DAYS_SMOKE:-2016-06-06}

echo "== prepare $SCENARIO (test week 2016-06-06..12, training May 2016)"
# --to is inclusive: the last test day is Sunday 12 June (its day ends Monday 4 a.m.).
# The six 0.2 % samples: May trains the forecast and RHC's P(d|o); June's test week is
# replayed (resampled at full density by demand.scale: its own volume per hour of the
# week, origins and destinations from every month's trips of the same day type and
# half-hour). No --network: the whole service area, straight-line movement.
movi prepare \
  --trips "$DATA"/trips/yellow_tripdata_2016-0{1,2,3,4,5,6}.sample.csv \
  --zones "$DATA/zones/taxi_zones.geojson" \
  --from 2016-06-06 --to 2016-06-12 \
  --train-from 2016-05-01 --train-to 2016-05-31 \
  --cache target/travel-time-cache \
  --name paper-june --out "$SCENARIO"
python3 - "$SCENARIO/prepare_report.json" "$CONFIG" <<'EOF'
import json, sys, tomllib
report = json.load(open(sys.argv[1]))
scale = tomllib.load(open(sys.argv[2], "rb"))["demand"]["scale"]
n = report["requests"]
print(f"test-week requests in the sample: {n}; × demand.scale {scale:g} ≈ {n * scale / 1e6:.2f} M "
      f"a week at full density (the paper: ≈ 2.8 M in its larger area)")
EOF
[[ -n "${PREPARE_ONLY:-}" ]] && exit 0

echo "== sweep: none and rhc at λ = 20"
movi sweep "${COMMON[@]}" --policy none,rhc --set lambda=20 --set day="$DAYS" \
  --seeds "$SEEDS" --out "$SWEEP"

echo "== DQN: the Q-network trained on the scenario's training days (May), λ = 10"
# The shipped network (assets/models/dqn-nyc.*, trained by the command below at 20000
# steps) unless DQN_MODEL names one or DQN_TRAIN=1 trains one at the protocol's own scale
# (8000 vehicles, demand.scale); its training log feeds the training-curve figure.
OUTDIR=$(dirname "$SWEEP")
mkdir -p "$OUTDIR"
if [[ -n "${DQN_TRAIN:-}" && -z "${DQN_MODEL:-}" ]]; then
  DQN_MODEL=$OUTDIR/dqn-paper-june.safetensors
  steps=${DQN_STEPS:-20000}
  [[ -n "${SMOKE:-}" ]] && steps=${DQN_STEPS:-120}
  # One whole-map pass per tick while training: the exact sequential update costs a
  # window pass per later vehicle after every move: 3x the CPU time in a 120-step probe.
  movi train dqn --scenario "$SCENARIO" --config "$CONFIG" --lambda 10 --steps "$steps" \
    --set dqn.refresh_after_moves=1000000 --checkpoint-every 1000 \
    --quiet --out "$DQN_MODEL"
  TRAIN_LOGS+=("${DQN_MODEL%.safetensors}.training.parquet")
elif [[ -z "${DQN_MODEL:-}" ]]; then
  TRAIN_LOGS+=(assets/models/dqn-nyc.training.parquet)
fi
# The DQN points read the network from their config (a path is no sweep axis); without
# one, `auto` runs the shipped network trained on this grid (and warns if none was).
DQN_CONFIG=$OUTDIR/paper-protocol-dqn.toml
cp "$CONFIG" "$DQN_CONFIG"
[[ -n "${DQN_MODEL:-}" ]] && printf '\n[models]\ndqn = "%s"\n' "$(realpath "$DQN_MODEL")" >> "$DQN_CONFIG"
# Evaluation with one whole-map pass per tick unless DQN_EXACT=1 (the exact sequential
# update of Algorithm 2 took 12x a whole-map pass per tick on the paper-scale synthetic
# day; README, DQN speed).
[[ -z "${DQN_EXACT:-}" ]] && printf '\n[dqn]\nrefresh_after_moves = 1000000\n' >> "$DQN_CONFIG"
DQN_COMMON=(--config "$DQN_CONFIG" "${COMMON[@]:2}")
echo "== sweep: dqn and dqn-star at λ = 10"
movi sweep "${DQN_COMMON[@]}" --policy dqn,dqn-star --set lambda=10 --set day="$DAYS" \
  --seeds "$SEEDS" "${DQN_EXTRA[@]}" --out "$SWEEP"

if [[ -n "${LAMBDA_SWEEP:-}" ]]; then
  echo "== λ sweep on Monday 6 June (one day): rhc and dqn at λ = 0..40"
  movi sweep "${DQN_COMMON[@]}" --set day=2016-06-06 --policy none,rhc,dqn \
    --set lambda=0,10,20,30,40 --seeds "$SEEDS" "${DQN_EXTRA[@]}" --out "$SWEEP-lambda"
  python3 analysis/figures.py "$SWEEP-lambda" --out "$FIGS-lambda"
fi

echo "== figures"
TRAIN_ARGS=()
[[ ${#TRAIN_LOGS[@]} -gt 0 ]] && TRAIN_ARGS=(--training "${TRAIN_LOGS[@]}")
python3 analysis/figures.py "$SWEEP" --out "$FIGS" "${TRAIN_ARGS[@]}"

echo "== table"
movi compare "$SWEEP" --average-over day
python3 - "$SWEEP" <<'EOF'
# The paper's headline changes (Section V) from the sweep: per policy, the mean over the
# week's days and seeds (each day its own simulation, as the paper).
import sys
from pathlib import Path
import polars as pl
rows = [pl.read_parquet(f) for f in Path(sys.argv[1]).rglob("summary.parquet")]
s = (pl.concat(rows, how="diagonal_relaxed").group_by("policy")
     .agg(pl.col("reject_rate", "mean_wait_s", "idle_cruising_s_per_accepted").mean(),
          n=pl.len()))
m = {r["policy"]: r for r in s.iter_rows(named=True)}
paper = {("dqn", "none"): ("−76 %", "−34 %", "+1.3 %"), ("dqn", "rhc"): ("−20 %", "−12 %", "+4.0 %"),
         ("dqn-star", "rhc"): ("≈ 0 %", "", ""),
         # Not stated by the paper; implied by its two DQN changes, e.g. 0.24 / 0.80 − 1.
         ("rhc", "none"): ("≈ −70 % implied", "≈ −25 % implied", "≈ −2.6 % implied")}
cols = ["reject_rate", "mean_wait_s", "idle_cruising_s_per_accepted"]
print("policy (seeds): reject %, wait min, idle cruising min per accepted")
for p, r in sorted(m.items()):
    print(f"  {p} ({r['n']}): {100 * r['reject_rate']:.2f}, {r['mean_wait_s'] / 60:.2f}, "
          f"{r['idle_cruising_s_per_accepted'] / 60:.2f}")
print("change (ours | paper): reject, wait, idle cruising")
for (a, b), ref in paper.items():
    if a in m and b in m:
        ch = [f"{100 * (m[a][c] / m[b][c] - 1):+.1f} %" if m[b][c] else "n/a" for c in cols]
        print(f"  {a} vs {b}: " + ", ".join(f"{o} | {q or '-'}" for o, q in zip(ch, ref)))
EOF
