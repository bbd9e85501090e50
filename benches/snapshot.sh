#!/usr/bin/env bash
# Snapshot size and time, and resume overhead, at paper scale (README, "Snapshot and
# resume"): 8000 vehicles, about 400 000 requests, one synthetic day, with RHC and the
# DQN. Each policy's day runs with one snapshot after tick 1439 (a day in) and is aborted
# right after it (as kill -9 would); the resume then reads and restores it and finishes.
# movi prints the snapshot's size and time and the restore's time; /usr/bin/time the
# CPU time and peak memory of each process.
#
#   benches/snapshot.sh [MOVI]      (MOVI: default target/release/movi)
#   DQN_REFRESH=1 benches/snapshot.sh   (the DQN's exact update: slower, same state size)
set -uo pipefail
cd "$(dirname "$0")/.."
MOVI=${1:-target/release/movi}
OUT=${OUT:-target/bench-snapshot}
DQN_REFRESH=${DQN_REFRESH:-1000000}
common=(--vehicles 8000 --set synthetic.weekday_requests=400000)
for policy in rhc dqn; do
  dir=$OUT/$policy
  rm -rf "$dir"
  extra=()
  [ "$policy" = dqn ] && extra=(--set "dqn.refresh_after_moves=$DQN_REFRESH")
  echo "== $policy"
  MOVI_TEST_ABORT_AFTER_TICK=1439 /usr/bin/time -f "day: %e s wall, %U s user, %S s sys, %M kB peak" \
    "$MOVI" run "${common[@]}" --policy "$policy" "${extra[@]}" \
    --snapshot-every-ticks 1439 --out "$dir" 2>&1 | grep -v '^warning\|^note' || true
  ls -l "$dir/.movi-snapshot/snapshot.bin"
  /usr/bin/time -f "resume: %e s wall, %U s user, %S s sys, %M kB peak" \
    "$MOVI" run "${common[@]}" --policy "$policy" "${extra[@]}" --resume "$dir" 2>&1 \
    | grep -v '^warning\|^note'
done
