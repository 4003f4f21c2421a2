#!/usr/bin/env bash
# The REPS safeguard study of docs/REPRODUCTION.md: Fig. 3a, 3b and 4 at four values of
# the dual ridge, Fig. 3a with 5 mu/D alternation rounds, in float64 and with MJX
# physics (for the paired backend comparison), and Fig. 6
# (the hand) at two ridges with the horizon read as a reset and once without it.
# Every run writes summary.json (with its health block) under OUT; JOBS runs share the
# device at once (the REPS grids are latency-bound on one GPU, so several overlap).
#
#   bash benchmarks/safeguard_sensitivity.sh [OUT] [PART] [JOBS] [SWEEP ARGS...]
#
# SWEEP ARGS are added to every sweep, e.g. `--set trials=3 --chunk-size 7` for a
# CPU-sized study.
# PART: fig3 (Fig. 3a and 3b with the extra Fig. 3a controls), fig4, pendulum (both),
# hand, or all (default). JOBS: parallel sweeps (default 1).
set -euo pipefail
out=${1:-runs/sensitivity}
part=${2:-all}
jobs=${3:-1}
shift $(( $# < 3 ? $# : 3 ))
extra="$*"
mkdir -p "$out"
{
case $part in fig3|fig4|pendulum|hand|all) ;; *) echo "PART must be fig3, fig4, pendulum, hand or all, got $part" >&2; exit 2;; esac
if [[ $part == fig4 || $part == pendulum || $part == all ]]; then
    for ridge in 1e-5 1e-4 1e-3 1e-2; do
        echo "fig4_swingup fig4_ridge$ridge --set reps.dual_ridge=$ridge"
    done
fi
if [[ $part == fig3 || $part == pendulum || $part == all ]]; then
    for ridge in 1e-5 1e-4 1e-3 1e-2; do
        echo "fig3a_balance fig3a_ridge$ridge --set reps.dual_ridge=$ridge"
        echo "fig3b_balance_delay fig3b_ridge$ridge --set reps.dual_ridge=$ridge"
    done
    echo "fig3a_balance fig3a_rounds5 --set reps.ml_rounds=5"
    echo "fig3a_balance fig3a_x64 --set x64=true"
    echo "fig3a_balance fig3a_mjx --set env.backend=mjx"
fi
if [[ $part == hand || $part == all ]]; then
    echo "fig6_hand fig6_ridge1e-3"
    echo "fig6_hand fig6_ridge1e-2 --set reps.dual_ridge=1e-2"
    echo "fig6_hand fig6_noreset --set reps.reset_at_horizon=false"
fi
} | xargs -P "$jobs" -L 1 bash -c '
    config=$0; name=$1; shift
    python -m gexplore.sweep --config "configs/$config.toml" --out "'"$out"'/$name" "$@" '"$extra"' > "'"$out"'/$name.log" 2>&1 \
        && echo "done $name" || echo "FAILED $name (see '"$out"'/$name.log)"
'
