#!/usr/bin/env bash
# movi against the Python simulator simobility 0.3.0 on the same day (README, Speed; results
# and their differences in benches/peers/RESULTS.md). Not part of .ci/run: it takes minutes.
#
#   benches/peers/run.sh                 # the small day, then the default day
#   VARIANTS=small benches/peers/run.sh  # the small day only (about a minute of CPU)
#
# 1. a venv target/peers-venv with simobility 0.3.0 (its sdist needs setuptools<66 and
#    --no-build-isolation; its dependencies come unpinned, as pip resolves them today);
# 2. movi's day: `movi run` with no dispatch, straight-line movement (simobility's router
#    draws straight lines), 1-minute ticks, requests.parquet on; the small day is a tenth of
#    the synthetic default (80 vehicles, 4 000 requests a weekday), the default day 800
#    vehicles and about 40 000 requests;
# 3. its requests and initial fleet exported for simobility (simobility_day.py export);
# 4. both timed as whole processes with /usr/bin/time, RUNS times each (default 3), in
#    turn; the table (medians) goes to OUT/results.md.
#
# Environment (all optional): MOVI (the movi binary; default target/release/movi, built when
# missing), OUT (default target/peers), RUNS, VARIANTS ("small default").
set -euo pipefail
cd "$(dirname "$0")/../.."

VENV=target/peers-venv
PY=$VENV/bin/python
OUT=${OUT:-target/peers}
RUNS=${RUNS:-3}
VARIANTS=${VARIANTS:-small default}
MOVI=${MOVI:-target/release/movi}
TIME=/usr/bin/time
[[ -x $TIME ]] || { echo "needs GNU time at /usr/bin/time (apt-get install time)" >&2; exit 1; }

if ! "$PY" -c "import simobility" 2>/dev/null; then
  echo "== venv $VENV: simobility 0.3.0"
  python3 -m venv "$VENV"
  "$PY" -m pip install -q 'setuptools<66' wheel
  "$PY" -m pip install -q --no-build-isolation simobility==0.3.0
fi
if [[ ! -x $MOVI ]]; then
  echo "== cargo build --release (movi)"
  cargo build --release --bin movi
fi

# No dispatch, straight lines at movi's straight model (√2 detour, 15 km/h), the same
# travel-time model for every empty leg, no learned demand forecast (nothing reads it).
COMMON=(run -q --policy none --set movement.model=straight --set models.eta=road
  --set models.demand=historical --set sim.step_s=60)
variant_args() {
  case $1 in
    small) echo "--vehicles 80 --set synthetic.weekday_requests=4000" ;;
    default) echo "--vehicles 800" ;;
    *) echo "unknown variant $1 (small, default)" >&2; return 1 ;;
  esac
}

mkdir -p "$OUT"
TIMES=$OUT/times.csv
echo "variant,sim,run,wall_s,user_s,sys_s,maxrss_kb" > "$TIMES"
timed() { # variant sim run command...
  local v=$1 s=$2 r=$3
  shift 3
  "$TIME" -f "%e,%U,%S,%M" -o "$OUT/time.tmp" "$@" > /dev/null
  echo "$v,$s,$r,$(cat "$OUT/time.tmp")" >> "$TIMES"
  echo "   $s run $r: wall,user,sys,maxrss_kb = $(cat "$OUT/time.tmp")"
}

for v in $VARIANTS; do
  read -r -a ARGS <<< "$(variant_args "$v")"
  D=$OUT/$v
  echo "== $v: movi ${COMMON[*]} ${ARGS[*]}"
  "$MOVI" "${COMMON[@]}" "${ARGS[@]}" --out "$D/movi"
  "$PY" benches/peers/simobility_day.py export "$D/movi" "$D/day"
  for r in $(seq 1 "$RUNS"); do
    timed "$v" movi "$r" "$MOVI" "${COMMON[@]}" "${ARGS[@]}" --out "$D/movi-timed"
    timed "$v" simobility "$r" "$PY" benches/peers/simobility_day.py run "$D/day" \
      --json "$D/simobility.json"
  done
done
rm -f "$OUT/time.tmp"
{
  echo "machine: $(nproc) cores, $(uname -srm); load average before the table: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "movi: $("$MOVI" --version 2>/dev/null || echo "$MOVI"), git $(git rev-parse --short HEAD 2>/dev/null || echo '?')"
  echo "simobility: $("$PY" -c 'import importlib.metadata as m; print(m.version("simobility"), "python", __import__("sys").version.split()[0], "transitions", m.version("transitions"), "numpy", m.version("numpy"))')"
  echo
  "$PY" benches/peers/simobility_day.py report "$OUT"
} | tee "$OUT/results.md"
