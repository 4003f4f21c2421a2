"""Sweeps past one device and one call: sharding, chunking, resume after interruption."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gexplore.engine import chunks
from gexplore import registry, sweep
from gexplore.config import ConfigError, make_config
from gexplore.ppo.learner import CPU_ENVS_PER_CHUNK
from gexplore.records.results import load_results

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(trials=2, iterations=3, episodes=3, horizon=10, figures=[], beta=[0.0, 0.5, 1.0], alpha=[0.1, 0.01])


def small(**kw):
    return make_config(**{**SMALL, **kw})


def cli(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "gexplore.sweep", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env={**os.environ, **(env or {})}, **kw)


def test_chunks_reuse_one_compiled_program():
    before = sweep.COMPILE_COUNT["grid"]
    # a shape of its own (episodes=2): no program of an earlier test is in the cache
    _, summary = sweep.run(small(episodes=2), progress=False, chunk_size=4)
    assert summary["chunks"] == 3  # 12 cells in chunks of 4
    assert sweep.COMPILE_COUNT["grid"] == before + 1


def test_chunked_results_equal_an_unchunked_run():
    whole, _ = sweep.run(small(), progress=False)
    parts, _ = sweep.run(small(), progress=False, chunk_size=5)  # last chunk padded
    np.testing.assert_allclose(parts["reward"].values, whole["reward"].values, rtol=1e-5, atol=1e-5)


def test_each_chunk_is_on_disk_as_soon_as_it_finishes(tmp_path):
    calls = []

    def stop_after_two():
        calls.append(len(list((tmp_path / "chunks").glob("chunk-*.npz"))) if (tmp_path / "chunks").exists() else 0)
        return calls[-1] >= 2

    with pytest.raises(sweep.Interrupted):
        sweep.run(small(), progress=False, chunk_size=4, folder=tmp_path, should_stop=stop_after_two)
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == ["chunk-00000.npz", "chunk-00001.npz"]


def test_resume_recomputes_nothing_that_finished_and_matches_an_uninterrupted_run(tmp_path):
    full, _ = sweep.run(small(), progress=False, chunk_size=4)
    with pytest.raises(sweep.Interrupted):
        sweep.run(small(), progress=False, chunk_size=4, folder=tmp_path,
                  should_stop=lambda: (tmp_path / "chunks" / "chunk-00000.npz").exists())
    resumed, summary = sweep.run(small(), progress=False, chunk_size=4, folder=tmp_path)
    assert summary["chunks_computed"] == 2
    np.testing.assert_array_equal(resumed["reward"].values, full["reward"].values)


def test_memory_limit_picks_a_chunk_that_fits():
    exe, _, _ = sweep.compiled_program(small(), 12, False)
    per_cell = chunks.program_bytes(exe) / 12
    size = sweep.plan_chunk_size(small(), 12, None, int(per_cell * 6), progress=False)
    assert 1 <= size < 12


def test_memory_limit_below_one_cell_is_an_error():
    with pytest.raises(ConfigError, match="memory limit"):
        sweep.plan_chunk_size(small(), 12, None, 10, progress=False)


def test_without_a_chunk_size_the_whole_grid_runs_when_it_fits_and_the_summary_says_why():
    _, summary = sweep.run(small(), progress=False)
    assert summary["chunk_size"] == 12 and summary["chunks"] == 1
    assert summary["chunk_size_rule"].startswith("automatic: the whole grid")


def test_a_given_chunk_size_is_recorded_as_given():
    _, summary = sweep.run(small(), progress=False, chunk_size=4)
    assert summary["chunk_size_rule"].startswith("given")


@pytest.mark.parametrize("per_cell, budget, expected", [
    (1e6, 1e9, 70),         # 70 MB of 1 GB: one program
    (1e8, 1e9, 10),         # 10 cells fit: 7 equal chunks of 10
    (1.5e7, 1e9, 35),       # 66 cells fit: two chunks of 35, not 66 + 4 padded to 66
    (1e10, 1e9, 1),         # not even one cell fits: one at a time
    (None, 1e9, 70),        # memory unknown: one program
    (1e6, None, 70),
])
def test_automatic_chunk_size_is_the_fewest_equal_chunks_that_fit_the_budget(per_cell, budget, expected):
    assert chunks.auto_chunk_size(70, per_cell, budget).size == expected


def test_a_cpu_cap_splits_the_grid_into_chunks_of_about_that_many_cells_with_the_least_padding():
    assert chunks.auto_chunk_size(70, 1e6, 1e9, cpu_cells=7).size == 7
    assert chunks.auto_chunk_size(72, 1e6, 1e9, cpu_cells=7).size == 6       # 12 chunks, none padded
    assert chunks.auto_chunk_size(25, 1e6, 1e9, cpu_cells=7).size == 5       # not 4 chunks of 7, 3 cells padded
    assert chunks.auto_chunk_size(71, 1e6, 1e9, cpu_cells=7).size == 6       # 72: the least padding from 5 to 7
    assert chunks.auto_chunk_size(6, 1e6, 1e9, cpu_cells=7).size == 6        # the grid is smaller
    assert chunks.auto_chunk_size(70, 1e8, 4e8, cpu_cells=7).size == 4       # memory allows fewer


def test_ppo_on_a_cpu_caps_a_chunk_at_the_cells_whose_envs_fit_its_envs_per_chunk():
    def cap(**kw):
        cfg = make_config(learner="ppo", task="point_mass", figures=[], **kw)
        return registry.learner("ppo").cpu_cells(cfg)

    assert cap(episodes=CPU_ENVS_PER_CHUNK // 2) == 2
    assert cap(episodes=16) == CPU_ENVS_PER_CHUNK // 16
    assert cap(episodes=CPU_ENVS_PER_CHUNK // 2, ppo={"eval_episodes": 1}) == 1   # the evaluation's envs count
    assert cap(episodes=2 * CPU_ENVS_PER_CHUNK) == 1


def test_automatic_chunks_are_a_multiple_of_the_device_count():
    assert chunks.auto_chunk_size(18, 1e6, 1e9, ndev=4).size == 20
    assert chunks.auto_chunk_size(70, 1e8, 1e9, ndev=4).size == 8      # 10 cells fit: 9 chunks of 8


def test_memory_limit_text_is_parsed_and_bad_text_is_named():
    assert sweep.parse_bytes("2GiB") == 2 * 2**30
    assert sweep.parse_bytes("512MiB") == 512 * 2**20
    with pytest.raises(ConfigError, match="memory limit"):
        sweep.parse_bytes("lots")


@pytest.mark.slow  # kept out of the default run for its time; `pytest -m slow` runs it
def test_sharded_over_four_devices_equals_one_device(tmp_path):
    args = ["--quiet", "--set", "trials=3", "--set", "iterations=3", "--set", "beta=[0,0.5,1]",
            "--set", "alpha=[0.1,0.01]", "--set", "figures=[]"]
    one = cli(*args, "--out", str(tmp_path / "one"))
    four = cli(*args, "--out", str(tmp_path / "four"), env={"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    assert one.returncode == 0 and four.returncode == 0, four.stderr
    s4 = json.loads((tmp_path / "four" / "summary.json").read_text())
    assert s4["devices"] == 4 and s4["chunk_size"] == 20  # 18 cells padded to a multiple of 4
    np.testing.assert_allclose(load_results(tmp_path / "four")["reward"].values,
                               load_results(tmp_path / "one")["reward"].values, rtol=1e-5, atol=1e-5)


@pytest.mark.slow  # kept out of the default run for its time; `pytest -m slow` runs it
def test_sigterm_stops_after_a_chunk_and_resume_gives_the_same_bits(tmp_path):
    args = ["--quiet", "--set", "trials=4", "--set", "iterations=15", "--set", "figures=[]", "--chunk-size", "4"]
    full = cli(*args, "--out", str(tmp_path / "full"))
    assert full.returncode == 0, full.stderr
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "gexplore.sweep", *args, "--out", str(run)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list(run.glob("chunks/chunk-*.npz")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "--resume" in err
    done = len(list((run / "chunks").glob("chunk-*.npz")))
    assert 1 <= done < 30  # 120 cells in chunks of 4
    resumed = cli("--quiet", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["chunks_computed"] == 30 - done
    np.testing.assert_array_equal(load_results(run)["reward"].values, load_results(tmp_path / "full")["reward"].values)


def test_a_signal_is_taken_while_a_chunk_computes_and_a_second_one_ends_the_run_at_once(tmp_path):
    """On the CPU the chunk's program runs on a worker thread, so the main thread takes a
    SIGTERM while it runs instead of after it."""
    iterations = 8000   # one chunk, long enough to be signalled twice within it
    proc = subprocess.Popen([sys.executable, "-m", "gexplore.sweep", "--set", "trials=1", "--set", "beta=[0.5]",
                             "--set", "alpha=[0.1]", "--set", f"iterations={iterations}", "--set", "figures=[]",
                             "--out", str(tmp_path / "run")], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    lines = iter(proc.stderr.readline, "")
    seen = []
    for line in lines:                       # wait for the chunk's progress
        seen.append(line)
        if "iteration 10/" in line:
            break
    proc.send_signal(signal.SIGTERM)
    for line in lines:
        seen.append(line)
        if "signal 15" in line:
            break
    proc.send_signal(signal.SIGTERM)
    seen += list(lines)
    proc.wait(timeout=300)
    assert not any(f"iteration {iterations}/" in line for line in seen), "".join(seen[-5:])
    assert proc.returncode == -signal.SIGTERM
    assert not (tmp_path / "run" / "results.nc").exists()


def test_resume_of_a_folder_without_a_sweep_is_a_named_error(tmp_path):
    proc = cli("--resume", str(tmp_path))
    assert proc.returncode == 2 and "manifest.json" in proc.stderr
