"""The smooth chain against the first-order chain at matched correlation time (docs/BEYOND.md).

    python -m benchmarks.smooth_chain_table RUN_FOLDER

RUN_FOLDER is a sweep of ``configs/fig1a_smooth_chain.toml`` (axes condition, alpha,
trial, iteration) whose conditions come in pairs ``chain beta=b`` / ``smooth_chain
beta=b``. Per b and scheme, at the alpha with the highest final mean reward: the final
reward and the mean over iterations (learning speed), mean ± SE over trials;
``rms_action_diff`` (RMS of a_{t+1} - a_t) at the first iteration (the initial policy,
the same mu for every alpha) and at the last; ``grad_norm`` at the first iteration;
and the spread of x at the last step under the initial policy (``x_std_initial``).
Then the smooth minus the chain differences (mean ± SE, the median and the three
lowest and highest of the mean over iterations), trial by trial (trial k of every
condition uses the same key: the same initial states; the chain's innovations come from
the policy gradient's one normal draw per iteration, ``gexplore.processes.chain``, the
smooth chain's from its own sampler, so a pair does not share its exploration noise).
"""

from __future__ import annotations

import sys

import numpy as np

from gexplore.records.results import load_results


def _se(v: np.ndarray) -> float:
    return float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def _fmt(v: np.ndarray) -> str:
    return f"{v.mean():+.4f} ± {_se(v):.4f}"


def main(folder: str) -> None:
    res = load_results(folder)
    reward = res["reward"]
    labels = [str(x) for x in reward.coords["condition"].values]
    betas = sorted({float(lab.split("beta=")[1]) for lab in labels if lab.startswith("chain beta=")})
    print("beta  scheme        alpha  final             mean over its     rms_diff it1  it15    "
          "grad_norm it1  x_std_last")
    cells = {}
    for b in betas:
        for scheme in ("chain", "smooth_chain"):
            label = f"{scheme} beta={b:g}"
            per = reward.sel(condition=label)
            alpha = float(per.coords["alpha"][int(np.argmax(per.values[..., -1].mean(axis=-1)))])
            v = per.sel(alpha=alpha).values                       # (trial, iteration)
            rms = res["rms_action_diff"].sel(condition=label, alpha=alpha).values
            gn = res["grad_norm"].sel(condition=label, alpha=alpha).values
            spread = (float(res["x_std_initial"].sel(condition=label).values[:, -1].mean())
                      if "x_std_initial" in res else float("nan"))
            cells[(b, scheme)] = v
            print(f"{b:<5g} {scheme:<13} {alpha:<6g} {_fmt(v[:, -1])}  {_fmt(v.mean(1))}  "
                  f"{rms[:, 0].mean():6.3f}  {rms[:, -1].mean():6.3f}  {gn[:, 0].mean():10.1f}    {spread:.3f}")
    print("beta  smooth - chain: final          mean over its      median (mean over its)  worst 3 / best 3 trials")
    for b in betas:
        s, c = cells[(b, "smooth_chain")], cells[(b, "chain")]
        d = np.sort(s.mean(1) - c.mean(1))
        print(f"{b:<5g} {_fmt(s[:, -1] - c[:, -1])}   {_fmt(d)}  {np.median(d):+.4f}  "
              f"{[round(float(x), 3) for x in d[:3]]} / {[round(float(x), 3) for x in d[-3:]]}")


if __name__ == "__main__":
    main(*sys.argv[1:])
