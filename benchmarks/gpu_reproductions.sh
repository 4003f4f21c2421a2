#!/usr/bin/env bash
# The REPS reproductions (Fig. 3a, 3b, 4) and their benchmarks, one after another,
# on whatever device JAX finds (written for one GPU). Each sweep prints its compile
# and run time and writes summary.json and the figures under OUT.
#
#   bash benchmarks/gpu_reproductions.sh [OUT] [PART]
#
# PART: pendulum (Fig. 3a with both backends, 3b, 4, the REPS update benchmark),
# hand (hand_speed and the Fig. 6 grid), phases (the per-phase tables of Fig. 3a,
# Fig. 4 and Fig. 6), landscapes (the dense beta landscapes of Fig. 3a, 3b, 4 and 6)
# or all (default: every part).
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
if [[ $part == phases || $part == all ]]; then
    python -m benchmarks.reps_phases --config configs/fig3a_balance.toml --widths 1,7,14,35,70 --repeats 2 \
        --phases features,dual,gls_mean,d_fit,weighted_ml,rollouts,iteration | tee "$out/phases_fig3a.txt"
    python -m benchmarks.reps_phases --config configs/fig4_swingup.toml --widths 1,7,14,35,70 --repeats 2 \
        --phases features,dual,gls_mean,d_fit,weighted_ml,rollouts,iteration | tee "$out/phases_fig4.txt"
    python -m benchmarks.hand_phases --widths 1,5,25 | tee "$out/phases_fig6.txt"
fi
if [[ $part == landscapes || $part == all ]]; then
    for fig in fig3a fig3b fig4 fig6; do sweep "landscape_$fig" "landscape_$fig"; done
fi
if [[ $part == reruns || $part == all ]]; then
    sweep fig3a_balance fig3a_30 --set trials=30
    sweep fig3b_balance_delay fig3b_30 --set trials=30
    sweep fig4_swingup fig4_30 --set trials=30
    sweep fig6_hand fig6_20 --set trials=20
fi
if [[ $part == beyond || $part == all ]]; then
    sweep fig4_smooth_chain fig4_smooth_chain
    sweep fig4_swingup fig4_chain
    sweep fig3a_balance fig3a_fit_beta_30 --set trials=30 --set reps.fit_beta=true
fi
