#!/usr/bin/env bash
# Instructions executed by one run, per function: a measure the host's noise cannot move
# (docs/speed-log.md, session 23). Alternating wall-clock rounds cannot tell changes of a
# few per cent apart on a shared host; cachegrind's counts can, but they are blind to what
# an instruction costs (a division's throughput, a cache miss): decide with both.
#
#   benches/instructions.sh OUT_PREFIX [BIN [movi run ARGS...]]
#
# BIN defaults to target/release/movi; ARGS to the exact DQN's paper-scale day
# (`-q --vehicles 8000 --set synthetic.weekday_requests=400000 --set output.requests=false
# --lambda 10 --policy dqn`, ~4 minutes under valgrind on the 2-core machine, about 50
# times the native run). Writes OUT_PREFIX.cachegrind (valgrind's counts) and
# OUT_PREFIX.functions.tsv (instructions per function, inlined code counted in the
# function it lands in, largest first) and prints the total and the top 15. Compare two
# builds with `join` on the function column, or side by side.
#
# Needs valgrind (Debian: `apt-get install valgrind`, with `cg_annotate`); not part of CI.
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ $# -lt 1 ]]; then
  sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
out=$1
shift
bin=${1:-target/release/movi}
[[ $# -gt 0 ]] && shift
if [[ $# -eq 0 ]]; then
  set -- -q --vehicles 8000 --set synthetic.weekday_requests=400000 \
    --set output.requests=false --lambda 10 --policy dqn
fi
command -v valgrind >/dev/null || { echo "instructions.sh: valgrind is not installed" >&2; exit 1; }
[[ -x $bin ]] || { echo "instructions.sh: no executable $bin (cargo build --release)" >&2; exit 1; }
if [[ -e $out.cachegrind || -e $out.functions.tsv ]]; then
  echo "instructions.sh: $out.cachegrind or $out.functions.tsv exists; not overwriting" >&2
  exit 1
fi

run_dir=$(mktemp -d)
trap 'rm -rf "$run_dir"' EXIT
valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file="$out.cachegrind" \
  "$bin" run "$@" --out "$run_dir/run" 2> "$run_dir/valgrind.log" >/dev/null || {
  tail -20 "$run_dir/valgrind.log" >&2
  exit 1
}

cg_annotate --show-percs=no --auto=no "$out.cachegrind" | python3 -c '
import re, sys, collections
per = collections.Counter()
for line in sys.stdin:
    # "  1,234,567  path/to/file.rs:some::function" (one row per file and function).
    m = re.match(r"^\s*([\d,]+)\s+([^\s:]+):(.+)$", line)
    if m:
        per[m.group(3).strip()] += int(m.group(1).replace(",", ""))
for fn, n in per.most_common():
    print(f"{n}\t{fn}")
' > "$out.functions.tsv"

total=$(grep -m1 -o 'I *refs: *[0-9,]*' "$run_dir/valgrind.log" | tr -dc '0-9')
printf 'total %s instructions (%s)\n' "$total" "$bin"
head -15 "$out.functions.tsv" | awk -F'\t' '{printf "%16s  %s\n", $1, substr($2, 1, 100)}'
