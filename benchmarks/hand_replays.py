"""Real replays of the tactile hand (Fig. 6) saved for the dual's checks.

Runs ``configs/fig6_hand.toml`` (MJX rollouts, the learner's own ``init`` and
``iteration``) for one trial at each of ``--betas`` and saves the replay that each of
the first ``--updates`` updates sees: the grouped replay's obs, next_obs, rewards and
mask (G = 3, M = 30, H = 30) and the trial's random Fourier features. That is all the
dual needs (:func:`gexplore.reps.hand.update_inputs` rebuilds its features from them),
about 60 kB per replay before compression.

    python -m benchmarks.hand_replays --out FILE.npz [--betas 0,0.5,1] [--updates 1] [--keep BETA:UPDATE]

``--keep`` saves only the replay of that beta and update (the other trials are still
run, so that it is the one the full command records); ``--source FILE`` takes the
replays from a file that the same command without ``--keep`` wrote. The test fixture
``tests/data/hand_replay.npz`` (beta 0.5, the sixth update's replay, 56 kB) is

    python -m benchmarks.hand_replays --out tests/data/hand_replay.npz --updates 6 --keep 0.5:5

:func:`load` reads a file back as (betas, updates, replays, rff params, the config).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gexplore.config import load_config
from gexplore.core import features as feats
from gexplore.reps import hand
from gexplore.sweep import add_cpu_scheduler_flag

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "fig6_hand.toml"
FIELDS = ("obs", "next_obs", "rewards", "mask")


def record(betas, updates: int, seed: int = 0) -> dict:
    """The replays of the first ``updates`` updates of one trial per beta: arrays
    (len(betas), updates, G, M, H, ...) plus the features (len(betas), ...)."""
    cfg = load_config(CONFIG, [f"seed={seed}"])
    exp = hand.make_experiment(cfg, num_iterations=updates)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(betas))
    hyper = {"beta": jnp.asarray(betas, jnp.float32)}
    state = jax.jit(jax.vmap(exp.init))(keys, hyper)
    step = jax.jit(jax.vmap(exp.iteration))
    seen = []
    for u in range(updates):
        seen.append({f: np.asarray(getattr(state.replay, f)) for f in FIELDS})
        if u + 1 < updates:
            state, _ = step(state, hyper)
    out = {f: np.stack([s[f] for s in seen], axis=1) for f in FIELDS}
    out["rff_weights"], out["rff_offsets"] = np.asarray(state.rff.omega), np.asarray(state.rff.phase)
    out["betas"], out["updates"] = np.asarray(betas, np.float32), np.arange(updates)
    return out


def keep(data: dict, beta: float, update: int) -> dict:
    """Only the replay of ``beta`` (one of data["betas"]) at ``update``, as a file of one."""
    b = int(np.flatnonzero(np.isclose(data["betas"], beta))[0])
    out = {f: data[f][b:b + 1, update:update + 1] for f in FIELDS}
    out["rff_weights"], out["rff_offsets"] = data["rff_weights"][b:b + 1], data["rff_offsets"][b:b + 1]
    out["betas"], out["updates"] = data["betas"][b:b + 1], data["updates"][update:update + 1]
    return out


def load(path):
    """(betas (B,), updates (U,), list over (b, u) of HandRollouts, list over b of RFFParams, the [reps] config)."""
    data = np.load(path)
    cfg = load_config(CONFIG).reps
    B, U = data["obs"].shape[:2]
    replays, rffs = [], []
    for b in range(B):
        rffs.append(feats.RFFParams(jnp.asarray(data["rff_weights"][b]), jnp.asarray(data["rff_offsets"][b])))
        for u in range(U):
            arrays = {f: jnp.asarray(data[f][b, u]) for f in FIELDS}
            zeros = jnp.zeros_like(arrays["obs"])
            G, M = arrays["rewards"].shape[:2]
            flags = jnp.zeros((G, M), jnp.float32)
            replays.append(hand.HandRollouts(actions=zeros, applied=zeros, start=flags.astype(jnp.int32),
                                             target=flags.astype(jnp.int32), dropped=flags, unstable=flags, **arrays))
    return data["betas"], data["updates"], replays, rffs, cfg


def main(argv=None):
    # the MJX hand rollout needs it on the CPU (gexplore.sweep.cli_xla_flags); set here,
    # not at import, so that importing this module (the tests do) changes nothing
    add_cpu_scheduler_flag()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--betas", default="0,0.5,1")
    p.add_argument("--updates", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep", default=None, help="BETA:UPDATE, save that replay only")
    p.add_argument("--source", default=None, help="take the replays from this file of the same command instead")
    args = p.parse_args(argv)
    if args.source:
        out = dict(np.load(args.source))
    else:
        out = record([float(b) for b in args.betas.split(",")], args.updates, args.seed)
    if args.keep:
        beta, update = args.keep.split(":")
        out = keep(out, float(beta), int(update))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **out)
    print(f"saved {args.out}: betas {out['betas'].tolist()}, updates {out['updates'].tolist()}, "
          f"{Path(args.out).stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
