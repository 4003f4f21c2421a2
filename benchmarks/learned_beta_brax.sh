#!/usr/bin/env bash
# A learned beta against the fixed-beta landscape on brax's inverted_pendulum
# (docs/BEYOND.md section 7): the config of section 3 (configs/brax_inverted_pendulum_pg.toml,
# 30 iterations of 10 episodes x 100 steps, param_std 0.1, the step scaled by the returns'
# spread) on brax's `generalized` backend for every run, since the look-ahead and the
# hypergradient differentiate the env's step and MJX is refused (section 3's grid ran MJX).
# Written for one GPU; each sweep prints its compile and run time into summary.json.
#
#   bash benchmarks/learned_beta_brax.sh OUT [--set KEY=VALUE ...]
#
# Extra arguments go to every sweep (a smoke run: --set trials=2 --set iterations=2).
# Runs, 50 trials each, at the grid's two fastest step sizes (alpha 0.01 and 0.03):
#   OUT/learned_{return,lookahead,hypergradient}  beta learned from beta0 0.05, 0.5, 0.99
#   OUT/fixed_beta0                               fixed beta = 0.05, 0.5, 0.99
#   OUT/landscape                                 fixed beta = 0, 0.1, ..., 1 at the same two step sizes
# then the tables of benchmarks/learned_beta_table, read at each of the two step sizes.
set -euo pipefail
out=${1:?usage: bash benchmarks/learned_beta_brax.sh OUT [--set KEY=VALUE ...]}
shift
mkdir -p "$out"
sweep() {
    python -m gexplore.sweep --config configs/brax_inverted_pendulum_pg.toml --set 'env={backend="generalized"}' \
        --set trials=50 --set 'figures=[]' --out "$out/$1" "${@:2}"
}
for objective in return lookahead hypergradient; do
    sweep "learned_$objective" --set pg.learn_beta=true --set pg.beta_objective="$objective" \
        --set 'beta=[0.05,0.5,0.99]' --set 'alpha=[0.01,0.03]' --set 'pg.beta_alpha=[0.05]' \
        --set experiment=\""brax_ip_learned_$objective"\" "$@"
done
sweep fixed_beta0 --set 'beta=[0.05,0.5,0.99]' --set 'alpha=[0.01,0.03]' \
    --set experiment=\"brax_ip_fixed_beta0\" "$@"
sweep landscape --set 'beta=[0.0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0]' --set 'alpha=[0.01,0.03]' \
    --set experiment=\"brax_ip_landscape\" "$@"
for alpha in 0.01 0.03; do
    for objective in return lookahead hypergradient; do
        echo "== alpha $alpha, objective $objective"
        python -m benchmarks.learned_beta_table "$out/learned_$objective" "$out/landscape" "$out/fixed_beta0" \
            --alpha "$alpha"
    done
done
