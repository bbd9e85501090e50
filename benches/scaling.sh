#!/usr/bin/env bash
# Time and memory of one simulated day against the size of the city (README, Speed: Scaling).
#
#   benches/scaling.sh [CSV]                  # default CSV: target/scaling/scaling.csv
#   SCALES="1 2" CITIES=nyc benches/scaling.sh
#   python3 analysis/scaling.py CSV --out assets/figures/scaling.png
#
# Scale k runs k × the paper's city, no dispatch, requests.parquet off:
# - synthetic: 8000·k vehicles and 400 000·k requests a weekday on the built-in city
#   (`movi run -q --vehicles 8000k --set synthetic.weekday_requests=400000k
#   --set output.requests=false`, the city's streets unchanged: a denser fleet);
# - nyc: the paper's New York, whole (straight-line movement; assets/experiments/
#   paper-protocol.toml, Monday 2016-06-06), 8000·k vehicles and the 0.2 % sample
#   resampled at 500·k (`--demand-scale`), on a scenario prepared from MOVI_DATA as
#   assets/experiments/paper-protocol.sh prepares it (once, into SCENARIO).
# Each run is timed as a whole process by /usr/bin/time (wall, user + system CPU, peak RSS);
# one row per run: city, scale, vehicles, requests (made after the warm-up, from the run's
# summary.parquet), run, wall_s, cpu_s, maxrss_mb, commit. On a loaded machine compare CPU
# time, and take RUNS > 1 for medians (analysis/scaling.py plots the median per scale).
#
# Environment (all optional): MOVI (binary; default target/release/movi, built when missing),
# SCALES (default "1 2 5 10"), CITIES (default "synthetic nyc"), RUNS (default 1),
# MOVI_DATA (default ../shared/data/nyc), SCENARIO (default target/scaling/nyc-scenario),
# PERF_DIR (set: each run also sampled by `perf record -F 49` into PERF_DIR/CITY-K.data;
# /usr/bin/time runs inside perf, so the times are movi's own; compare the two ends with
# `perf report -i PERF_DIR/synthetic-1.data --no-children --sort symbol`).
set -euo pipefail
cd "$(dirname "$0")/.."

CSV=${1:-target/scaling/scaling.csv}
MOVI=${MOVI:-target/release/movi}
SCALES=${SCALES:-1 2 5 10}
CITIES=${CITIES:-synthetic nyc}
RUNS=${RUNS:-1}
DATA=${MOVI_DATA:-../shared/data/nyc}
SCENARIO=${SCENARIO:-target/scaling/nyc-scenario}
WORK=$(dirname "$CSV")/runs
TIME=/usr/bin/time
[[ -x $TIME ]] || { echo "needs GNU time at /usr/bin/time (apt-get install time)" >&2; exit 1; }
if [[ ! -x $MOVI ]]; then
  echo "== cargo build --release (movi)"
  cargo build --release --bin movi
fi
COMMIT=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
mkdir -p "$WORK"
[[ -s $CSV ]] || echo "city,scale,vehicles,requests,run,wall_s,cpu_s,maxrss_mb,commit" > "$CSV"

if [[ " $CITIES " == *" nyc "* && ! -f $SCENARIO/scenario.json ]]; then
  echo "== prepare $SCENARIO (the paper's New York: test week 2016-06-06..12, training May)"
  "$MOVI" prepare \
    --trips "$DATA"/trips/yellow_tripdata_2016-0{1,2,3,4,5,6}.sample.csv \
    --zones "$DATA/zones/taxi_zones.geojson" \
    --from 2016-06-06 --to 2016-06-12 --train-from 2016-05-01 --train-to 2016-05-31 \
    --cache target/travel-time-cache --name paper-june --out "$SCENARIO"
fi

for city in $CITIES; do
  for k in $SCALES; do
    vehicles=$((8000 * k))
    case $city in
      synthetic)
        ARGS=(run -q --vehicles "$vehicles" --set "synthetic.weekday_requests=$((400000 * k))"
          --set output.requests=false) ;;
      nyc)
        ARGS=(run -q --config assets/experiments/paper-protocol.toml --scenario "$SCENARIO"
          --vehicles "$vehicles" --demand-scale $((500 * k)) --set output.requests=false) ;;
      *) echo "unknown city $city (synthetic, nyc)" >&2; exit 1 ;;
    esac
    for r in $(seq 1 "$RUNS"); do
      out=$WORK/$city-$k
      echo "== $city ${k}× run $r: movi ${ARGS[*]}"
      PERF=()
      if [[ -n ${PERF_DIR:-} ]]; then
        mkdir -p "$PERF_DIR"
        PERF=(perf record -q -F 49 -o "$PERF_DIR/$city-$k.data" --)
      fi
      "${PERF[@]}" "$TIME" -f "%e %U %S %M" -o "$WORK/time.txt" "$MOVI" "${ARGS[@]}" --out "$out"
      read -r wall user sys rss < "$WORK/time.txt"
      requests=$(python3 -c "import pyarrow.parquet as pq, sys
print(pq.read_table(sys.argv[1]).column('requests')[0].as_py())" "$out/summary.parquet")
      row="$city,$k,$vehicles,$requests,$r,$wall,$(awk "BEGIN{print $user + $sys}"),$((rss / 1024)),$COMMIT"
      echo "$row" | tee -a "$CSV"
    done
  done
done
