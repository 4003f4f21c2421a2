#!/usr/bin/env bash
# The REPS reproductions (Fig. 3a, 3b, 4) and their benchmarks, one after another,
# on whatever device JAX finds (written for one GPU). Each sweep prints its compile
# and run time and writes summary.json and the figures under OUT.
#
#   bash benchmarks/gpu_reproductions.sh [OUT] [PART]
#
# PART: pendulum (Fig. 3a with both backends, 3b, 4, the REPS update benchmark),
# hand (hand_speed and the Fig. 6 grid) or all (default).
set -euo pipefail
out=${1:-runs/reproductions}
part=${2:-all}
mkdir -p "$out"
sweep() { python -m gexplore.sweep --config "configs/$1.toml" --out "$out/$2" "${@:3}"; }

if [[ $part == pendulum || $part == all ]]; then
    sweep fig3a_balance fig3a
    sweep fig3a_balance fig3a_mjx --set env.backend=mjx
    sweep fig3b_balance_delay fig3b
    sweep fig4_swingup fig4
    python -m benchmarks.reps_speed | tee "$out/reps_speed.json"
fi
if [[ $part == hand || $part == all ]]; then
    python -m benchmarks.hand_speed --batches 30 256 1024 | tee "$out/hand_speed.json"
    sweep fig6_hand fig6
fi
