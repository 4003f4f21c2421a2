"""Where the run time of the tactile hand's rollout program goes on a GPU: its kernels.

Runs the rollout program of :mod:`benchmarks.investigations.hand_rollout_compile`
(``--cells`` cells of Fig. 6's 30 new rollouts) once to compile, then once under
``jax.profiler.trace``, and prints from the trace one JSON line of totals (the run's wall
time, the summed kernel time on the device, the kernel count, and per policy step and per
physics slot) and one line per kernel name among the ``--top`` by summed time (count,
summed and mean microseconds). A kernel's name is XLA's fusion name, so the lines say
which operations the time goes to, not which MJX function. The trace keeps at most a
million events; where a run has more (`trace_cut`), the per-slot figures are over the
span the kept events cover::

    python -m benchmarks.investigations.hand_rollout_profile [--cells 25] [--top 25] [--out DIR]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import tempfile
import time

import jax

from benchmarks.investigations.hand_rollout_compile import program


CAP = 1_000_000   # the perfetto trace keeps at most this many events: a longer run is cut


def threads(trace: dict) -> dict:
    """(pid, tid) -> "process/thread" name for the trace's threads."""
    ev = trace["traceEvents"]
    procs = {e["pid"]: e["args"]["name"] for e in ev if e.get("ph") == "M" and e.get("name") == "process_name"}
    return {(e["pid"], e["tid"]): f"{procs.get(e['pid'], e['pid'])}/{e['args']['name']}" for e in ev
            if e.get("ph") == "M" and e.get("name") == "thread_name"}


def kernel_events(trace: dict, names: dict) -> list[dict]:
    """The device's kernels and copies: the events of a GPU's stream threads, or on a CPU
    the XLA ops of its XLA threads (not the executor and loop events that contain them);
    `names` from :func:`threads`."""
    events = [e for e in trace["traceEvents"] if e.get("ph") == "X" and "dur" in e]
    gpu = {k for k, n in names.items() if "/device:GPU" in n and "Stream" in n}
    if gpu:
        return [e for e in events if (e["pid"], e["tid"]) in gpu]
    cpu = {k for k, n in names.items() if "/tf_XLA" in n}
    skip = ("ThunkExecutor", "while", "conditional", "call")
    return [e for e in events if (e["pid"], e["tid"]) in cpu and not e["name"].startswith(skip)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=25)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--config", default="configs/fig6_hand.toml")
    ap.add_argument("--out", default=None, help="folder for the trace (default: a temporary one)")
    args = ap.parse_args(argv)
    if args.cells < 1:
        ap.error(f"--cells must be an integer >= 1, got {args.cells}")
    cfg, env, jitted, call_args = program(args.cells, args.config)
    jax.block_until_ready(jitted(*call_args))
    out = args.out or tempfile.mkdtemp(prefix="hand_profile_")
    with jax.profiler.trace(out, create_perfetto_trace=True):
        t0 = time.perf_counter()
        jax.block_until_ready(jitted(*call_args))
        wall = time.perf_counter() - t0
    files = glob.glob(os.path.join(out, "**", "perfetto_trace.json.gz"), recursive=True)
    if not files:
        raise SystemExit(f"no perfetto_trace.json.gz under {out}")
    with gzip.open(max(files, key=os.path.getmtime)) as f:
        trace = json.load(f)
    names = threads(trace)
    kernels = kernel_events(trace, names)
    by_thread = collections.Counter()
    per_name = collections.defaultdict(lambda: [0, 0.0])
    for e in kernels:
        by_thread[names.get((e["pid"], e["tid"]), "?")] += e["dur"]
        per_name[e["name"]][0] += 1
        per_name[e["name"]][1] += e["dur"]
    total = sum(v[1] for v in per_name.values())
    span = (max(e["ts"] + e["dur"] for e in kernels) - min(e["ts"] for e in kernels)) / 1e6 if kernels else 0.0
    cut = len(trace["traceEvents"]) >= CAP
    covered = span / wall if cut else 1.0        # the share of the run the kept events cover
    ph = env.physics
    per_rollout = cfg.reps.horizon * (ph.ticks_per_step * ph.physics_steps_per_tick + 1)
    slots = per_rollout * covered                 # policy steps x physics slots in the kept events
    print(json.dumps({"device": jax.devices()[0].device_kind, "cells": args.cells, "wall_s": round(wall, 3),
                      "trace_cut": cut, "kernel_span_s": round(span, 3), "kernel_s": round(total / 1e6, 3),
                      "kernels": len(kernels), "kernels_per_slot": round(len(kernels) / max(slots, 1e-9), 1),
                      "kernel_us_per_slot": round(total / max(slots, 1e-9), 1),
                      "busy_s": {k: round(v / 1e6, 3) for k, v in by_thread.most_common(6)}}))
    for name, (count, dur) in sorted(per_name.items(), key=lambda kv: -kv[1][1])[: args.top]:
        print(json.dumps({"kernel": name[:80], "count": count, "sum_us": round(dur), "mean_us": round(dur / count, 2),
                          "share": round(dur / total, 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
