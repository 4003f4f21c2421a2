#!/usr/bin/env bash
# The one-GPU job of PPO with the beta chain (docs/BEYOND.md, section 9): on one task,
# brax's PPO as the anchor of gexplore's white-noise PPO, then each exploration scheme
# as one sweep (one program) at the same budget and PPO settings, writing under OUT,
# ending with the tables.
#
#   bash benchmarks/ppo_grid.sh OUT [STEP ...]
#
# STEP (default: all, in this order):
#   anchor    python -m benchmarks.ppo_anchor: brax's PPO and gexplore's white PPO, SEEDS
#             seeds each, one JSON line (also in OUT/anchor.json)
#   anchor-gexplore, anchor-brax-a, anchor-brax-b, anchor-combine: the same in four
#             calls (gexplore's side; brax's first and second half of the seeds, one
#             trainer compile per seed; the merged line in OUT/anchor.json), for a
#             command-time limit; not in the default list
#   anchor-brax:F:N  brax's seeds F .. F+N-1 (OUT/anchor_brax_F.json); anchor-combine
#             merges every OUT/anchor_brax_*.json with OUT/anchor_gexplore.json
#   chain     the beta landscape of the chain, exact ratio: 7 beta x SEEDS trials
#   marginal  the same with the per-step marginal ratio (gSDE's density)
#   white     state-independent white noise (beta unused: one value)
#   gsde8     piecewise, theta redrawn every 8 steps, marginal ratio (gSDE, sde_sample_freq = 8)
#   pink      colored action noise, exponent 1, exact ratio
#   tables    gexplore.report of every run folder present: reward per step, return and
#             RMS action difference per beta; the chain paired over its betas and
#             against the marginal ratio; the baselines paired against white; each
#             beta of both ratios against white, and gSDE n = 8 against the marginal
#             ratio's beta = 1 (gSDE every step; report --against 1.0)
#
# Environment: TASK (brax:inverted_pendulum; brax:reacher, playground:CartpoleSwingup,
# playground:AcrobotSwingup, playground:FingerSpin, playground:CheetahRun run alike,
# playground: tasks need `pip install playground`, whose DM Control ports bring their
# XML files and download nothing), BACKEND (mjx; brax tasks only), and the sizes below.
# PARALLEL=1 runs the STEPs as concurrent processes on one card, each step's output in
# OUT/STEP.log (":" as "_"), JAX's preallocation off so that they share the card's
# memory, and waits for all; `tables` and `anchor-combine` run after them. The card
# time-slices the processes: 4 copies of `white` at N=5 (`N=5 bash
# benchmarks/ppo_grid.sh OUTk white`, k = 1..4, started together, preallocation off)
# took 62 s of run each against 16.9 s for one alone (one H100), so what PARALLEL saves
# is the overlap of their
# compiles and starts (105 s of wall for the 4 against 60 s for one), not card time; the
# compile and run times in each step's summary are then those of a shared card.
# AS_BRAX=1 makes gexplore's four estimates those of brax's PPO in every step (the
# advantage, the step at the time limit, when advantages are computed and when the
# observation statistics are updated: benchmarks/ppo_anchor.py --as-brax).
# EVAL=N (default 0) adds N episodes of the noise-free mean policy to every iteration of
# every sweep (ppo.eval_episodes: metrics eval_reward, eval_return, which `tables` then
# reports too), the return of what PPO learned apart from what its noise costs.
# CHUNK=C runs each sweep in chunks of C cells (gexplore.sweep --chunk-size), so that a
# grid longer than one command may run can be stopped between chunks (SIGTERM, e.g.
# `timeout`) and continued: a step whose run folder holds chunks but no results.nc
# resumes it (gexplore.sweep --resume) instead of starting anew.
# TINY=1 replaces the sizes by a CPU check (2 trials, 2 iterations, tiny networks),
# which is how every step of this script was run before it shipped:
#
#   TINY=1 BACKEND=generalized bash benchmarks/ppo_grid.sh /tmp/ppo_grid_tiny
#
# The budget: N updates of E episodes of H steps (N x E x H env steps per seed; the
# sweeps run N + 1 iterations, the last iteration's episodes being the evaluation after
# N updates, as benchmarks/ppo_anchor.py's docstring says). The default, 45 updates of
# 64 envs x 1,000 steps in 8 minibatches (2.88 M env steps), is where brax's PPO reached
# its plateau on inverted_pendulum in a 2-seed run of the anchor on a 2-core CPU
# (generalized backend): 5 / 268 / 944 / 988 after 0 / 15 / 30 / 45 updates, gexplore's
# white PPO 5 / 282 / 659 / 981 (docs/BEYOND.md, section 9). The PPO settings are those
# of brax's tuned inverted_pendulum run (learning rate 3e-4, entropy cost 1e-2,
# discount 0.97, reward scaling 10, clip 0.3, 4 epochs, no gradient clip), with
# brax's unroll made a whole episode so that both learners see the same batches.
# The chain's and piecewise's exact ratio need a white floor (ppo.base_std, BEYOND
# section 9); the chain runs here with BASE_STD for both ratios.
set -euo pipefail

OUT=${1:?usage: bash benchmarks/ppo_grid.sh OUT [STEP ...]}
shift
STEPS=${*:-anchor chain marginal white gsde8 pink tables}
TASK=${TASK:-brax:inverted_pendulum}
BACKEND=${BACKEND:-mjx}
if [[ "${TINY:-0}" == 1 ]]; then
  H=${H:-20}; E=${E:-4}; N=${N:-2}; M=${M:-2}; HIDDEN=${HIDDEN:-"8 8"}; SEEDS=${SEEDS:-2}; NUM_EVALS=${NUM_EVALS:-3}
else
  H=${H:-1000}; E=${E:-64}; N=${N:-45}; M=${M:-8}; HIDDEN=${HIDDEN:-"64 64"}; SEEDS=${SEEDS:-10}; NUM_EVALS=${NUM_EVALS:-4}
fi
LR=${LR:-3e-4}; EPOCHS=${EPOCHS:-4}; DISCOUNT=${DISCOUNT:-0.97}; LAMBDA=${LAMBDA:-0.95}; CLIP=${CLIP:-0.3}
ENTROPY=${ENTROPY:-0.01}; REWARD_SCALE=${REWARD_SCALE:-10.0}; GRAD_NORM=${GRAD_NORM:-inf}; INIT_STD=${INIT_STD:-1.0}
BASE_STD=${BASE_STD:-0.1}
BETAS=${BETAS:-"[0.0,0.05,0.1,0.2,0.3,0.5,1.0]"}
NAME=$(echo "${TASK#*:}" | tr '[:upper:]' '[:lower:]')
mkdir -p "$OUT"

hidden_list="[$(echo $HIDDEN | tr ' ' ',')]"
common=(--config configs/ppo_inverted_pendulum_smoke.toml --set "task=$TASK")
[[ "$TASK" == brax:* ]] && common+=(--set "env.backend=\"$BACKEND\"")
common+=(--set "trials=$SEEDS" --set "iterations=$((N + 1))" --set "episodes=$E" --set "horizon=$H"
         --set "alpha=[$LR]" --set "ppo.hidden_sizes=$hidden_list" --set "ppo.epochs=$EPOCHS"
         --set "ppo.minibatches=$M" --set "ppo.discount=$DISCOUNT" --set "ppo.gae_lambda=$LAMBDA"
         --set "ppo.clip=$CLIP" --set "ppo.entropy_coef=$ENTROPY" --set "ppo.reward_scale=$REWARD_SCALE"
         --set "ppo.max_grad_norm=$GRAD_NORM" --set "ppo.init_std=$INIT_STD" --set "figures=[]")

anchor_extra=()
if [[ "${AS_BRAX:-0}" == 1 ]]; then   # gexplore's estimates as brax's PPO makes them (ppo_anchor --as-brax)
  as_brax=$(python -c 'from benchmarks.ppo_anchor import AS_BRAX
print("\n".join(f"ppo.{k}=\"{v}\"" for k, v in AS_BRAX.items()))')   # one source: ppo_anchor's AS_BRAX
  while read -r setting; do common+=(--set "$setting"); done <<< "$as_brax"
  anchor_extra=(--as-brax)
fi
[[ "${EVAL:-0}" != 0 ]] && common+=(--set "ppo.eval_episodes=$EVAL")

sweep() {  # sweep NAME OVERRIDE...: a new run, or the resumption of an unfinished one
  local run=$1; shift
  if [[ -f "$OUT/$run/manifest.json" && ! -f "$OUT/$run/results.nc" ]]; then
    echo "=== $run (resumed from its chunks): $(date -u +%H:%M:%S)"
    python -m gexplore.sweep --resume "$OUT/$run"
    return
  fi
  echo "=== $run: $(date -u +%H:%M:%S)"
  python -m gexplore.sweep "${common[@]}" --set "experiment=\"ppo_${NAME}_$run\"" "$@" ${CHUNK:+--chunk-size "$CHUNK"} \
    --out "$OUT/$run" --overwrite
}

anchor() {  # anchor OUTFILE ARG...: benchmarks.ppo_anchor at this script's settings
  local file=$1; shift
  echo "=== anchor $*: $(date -u +%H:%M:%S)"
  python -m benchmarks.ppo_anchor --task "$TASK" --backend "$BACKEND" --envs "$E" --horizon "$H" \
    --iterations "$N" --hidden $HIDDEN --learning-rate "$LR" --epochs "$EPOCHS" --minibatches "$M" \
    --discount "$DISCOUNT" --gae-lambda "$LAMBDA" --clip "$CLIP" --entropy-cost "$ENTROPY" \
    --reward-scale "$REWARD_SCALE" --max-grad-norm "$GRAD_NORM" --init-std "$INIT_STD" \
    --num-evals "$NUM_EVALS" "${anchor_extra[@]}" "$@" | tee "$file"
}
brax_part() {  # brax_part NAME FIRST COUNT: brax's seeds FIRST .. FIRST+COUNT-1 into OUT/anchor_brax_NAME.json
  anchor "$OUT/anchor_brax_$1.json" --side brax --seeds "$3" --first-seed "$2"
}
HALF=$((SEEDS / 2))

if [[ "${PARALLEL:-0}" == 1 ]]; then
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  pids=(); late=()
  for step in $STEPS; do
    case $step in
      tables|anchor-combine) late+=("$step") ;;
      *) echo "=== $step (parallel): $(date -u +%H:%M:%S)"
         PARALLEL=0 bash "$0" "$OUT" "$step" > "$OUT/${step//:/_}.log" 2>&1 &
         pids+=($!) ;;
    esac
  done
  status=0
  for pid in "${pids[@]}"; do wait "$pid" || status=1; done
  echo "=== parallel steps done: $(date -u +%H:%M:%S), status $status"
  [[ ${#late[@]} -gt 0 ]] && PARALLEL=0 bash "$0" "$OUT" "${late[@]}"
  exit $status
fi

for step in $STEPS; do
  case $step in
    anchor) anchor "$OUT/anchor.json" --seeds "$SEEDS" ;;
    anchor-gexplore) anchor "$OUT/anchor_gexplore.json" --side gexplore --seeds "$SEEDS" ;;
    anchor-brax-a) brax_part a 0 "$HALF" ;;
    anchor-brax-b) brax_part b "$HALF" "$((SEEDS - HALF))" ;;
    anchor-brax:*:*)
      IFS=: read -r _ first count <<< "$step"
      brax_part "$first" "$first" "$count" ;;
    anchor-combine)
      python -m benchmarks.ppo_anchor --combine "$OUT/anchor_gexplore.json" "$OUT"/anchor_brax_*.json \
        | tee "$OUT/anchor.json" ;;
    chain) sweep chain --set "beta=$BETAS" --set 'ppo.exploration="chain"' --set 'ppo.likelihood="exact"' \
             --set "ppo.base_std=$BASE_STD" ;;
    marginal) sweep marginal --set "beta=$BETAS" --set 'ppo.exploration="chain"' --set 'ppo.likelihood="marginal"' \
             --set "ppo.base_std=$BASE_STD" ;;
    white) sweep white --set "beta=[1.0]" --set 'ppo.exploration="white"' ;;
    gsde8) sweep gsde8 --set "beta=[1.0]" --set 'ppo.exploration="piecewise"' --set "ppo.block_length=8" \
             --set 'ppo.likelihood="marginal"' --set "ppo.base_std=$BASE_STD" ;;
    pink) sweep pink --set "beta=[1.0]" --set 'ppo.exploration="colored"' --set "ppo.color_exponent=1.0" \
             --set 'ppo.likelihood="exact"' ;;
    tables)
      for run in chain marginal white gsde8 pink; do
        [[ -d "$OUT/$run" ]] || continue
        echo "=== table: $run"
        extra=(); [[ $run == chain ]] && extra=(--pairs)
        grep -q '^eval_episodes = [1-9]' "$OUT/$run/config.toml" && extra+=(--metric eval_return)
        [[ $run == chain && -d "$OUT/marginal" ]] && extra+=(--compare "$OUT/marginal")
        [[ $run == gsde8 || $run == pink ]] && [[ -d "$OUT/white" ]] && extra+=(--compare "$OUT/white")
        python -m gexplore.report "$OUT/$run" --metric return --metric rms_action_diff "${extra[@]}"
      done
      for pair in "chain white" "marginal white" "gsde8 marginal"; do
        set -- $pair
        [[ -d "$OUT/$1" && -d "$OUT/$2" ]] || continue
        echo "=== $1 minus $2 at beta = 1"
        python -m gexplore.report "$OUT/$1" --compare "$OUT/$2" --against 1.0 | grep minus
      done ;;
    *) echo "unknown step $step (anchor anchor-gexplore anchor-brax-a anchor-brax-b anchor-brax:F:N anchor-combine chain marginal" \
            "white gsde8 pink tables)" >&2; exit 2 ;;
  esac
done
