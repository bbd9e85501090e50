#!/usr/bin/env bash
# Fixed vs mean DQN feature scaling on the synthetic city: same seed, same 4000-step
# schedule, then the default Monday with seeds 1-3 (README, DQN: "Fixed or mean scaling").
#   assets/experiments/feature-scale-ab.sh   (about 9 min of CPU; writes out/scale-ab/)
set -euo pipefail
cd "$(dirname "$0")/../.."
mkdir -p out/scale-ab
# The movi to run (default: the release build; `cargo build --release` first).
M=${MOVI:-target/release/movi}
for s in fixed mean; do
  "$M" train dqn --quiet --steps 4000 --lambda 10 \
    --set dqn.epsilon_steps=1500 --set dqn.alpha_steps=2000 --set dqn.feature_scale=$s \
    --out out/scale-ab/dqn-$s.safetensors
done
for s in fixed mean; do
  for seed in 1 2 3; do
    "$M" run --quiet --policy dqn --lambda 10 --seed $seed --set dqn.feature_scale=$s \
      --set models.dqn=out/scale-ab/dqn-$s.safetensors --set output.requests=false \
      --out out/scale-ab/eval-$s-$seed
  done
done
echo finished
