#!/usr/bin/env bash
# The DQN's cost at paper scale (docs/dqn.md, Speed): no dispatch, the exact sequential
# update, and one whole-map pass per tick, three runs each alternating; prints wall and CPU
# (user) seconds per run, and keeps each run's directory (dqn_decisions.parquet counts the
# decisions, moves and passes).
#   cargo build --release && assets/experiments/dqn-speed.sh   (about 3 minutes; out/dqn-speed/)
set -euo pipefail
cd "$(dirname "$0")/../.."
M=${MOVI:-target/release/movi}
out=out/dqn-speed
mkdir -p "$out"
base=(run -q --vehicles 8000 --set synthetic.weekday_requests=400000 --set output.requests=false --lambda 10)
for i in 1 2 3; do
  for p in none exact pass; do
    case $p in
      none) args=(--policy none) ;;
      exact) args=(--policy dqn) ;;
      pass) args=(--policy dqn --set dqn.refresh_after_moves=1000000) ;;
    esac
    rm -rf "$out/$p-$i"
    /usr/bin/time -f "$p run $i: %e s wall, %U s user" "$M" "${base[@]}" "${args[@]}" --out "$out/$p-$i"
  done
done
