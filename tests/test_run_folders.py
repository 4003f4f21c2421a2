"""A run folder holds one run: its manifest and every chunk carry the config's hash; a
folder of another run is refused by name, never read under new labels."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gexplore import sweep
from gexplore.config import make_config
from gexplore.engine.chunks import chunk_path, load_chunk
from gexplore.records import folder as run_folder
from gexplore.records.folder import RunFolderError
from gexplore.records.outputs import write_outputs
from gexplore.records.results import load_results

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(trials=2, iterations=3, episodes=3, horizon=10, figures=[], beta=[0.0, 0.5, 1.0], alpha=[0.1, 0.01])


def small(**kw):
    return make_config(**{**SMALL, **kw})


def finished_run(path, cfg=None, **run_kw):
    """A folder as the command line leaves it: chunks, manifest and the outputs."""
    cfg = cfg or small()
    results, summary = sweep.run(cfg, progress=False, folder=path, chunk_size=4, **run_kw)
    write_outputs(cfg, results, summary, path)
    return results


def cli(*args):
    return subprocess.run([sys.executable, "-m", "gexplore.sweep", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env={**os.environ})


def test_the_manifest_and_every_chunk_carry_the_hash_of_the_config(tmp_path):
    finished_run(tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    identity = run_folder.run_identity(small().to_dict())
    assert manifest["config_hash"] == identity.config_hash and manifest["code_hash"] == identity.code_hash
    for c in range(3):  # 12 cells in chunks of 4
        tag = json.loads(str(load_chunk(chunk_path(tmp_path, c))[run_folder.RUN_TAG_KEY]))
        assert tag == {"config_hash": identity.config_hash, "code_hash": identity.code_hash, "chunk": c,
                       "cells": [4 * c, 4 * c + 4]}


def test_the_config_hash_changes_with_any_field():
    assert run_folder.run_identity(small().to_dict()).config_hash != \
        run_folder.run_identity(small(alpha=[0.1, 0.02]).to_dict()).config_hash


@pytest.mark.parametrize("other,named", [
    (dict(beta=[0.0, 0.3, 1.0], alpha=[0.2, 0.01]), ["alpha: [0.1, 0.01] in the folder, [0.2, 0.01] here",
                                                     "beta: [0.0, 0.5, 1.0] in the folder, [0.0, 0.3, 1.0] here"]),
    (dict(trials=3), ["trials: 2 in the folder, 3 here"]),
])
def test_a_folder_of_another_config_is_refused_naming_the_fields_that_differ(tmp_path, other, named):
    finished_run(tmp_path)
    with pytest.raises(RunFolderError) as err:
        sweep.run(small(**other), progress=False, folder=tmp_path, chunk_size=4)
    for text in named:
        assert text in str(err.value)


def test_a_chunk_file_of_another_run_is_refused(tmp_path):
    finished_run(tmp_path / "a")
    finished_run(tmp_path / "b", small(seed=1))
    os.replace(chunk_path(tmp_path / "b", 1), chunk_path(tmp_path / "a", 1))
    with pytest.raises(RunFolderError, match="chunk-00001.npz belongs to another run"):
        sweep.run(small(), progress=False, folder=tmp_path / "a", chunk_size=4)


def test_a_folder_resumed_in_another_chunk_size_is_refused(tmp_path):
    finished_run(tmp_path)
    with pytest.raises(RunFolderError, match="chunks of 4 cells, this run's are 6"):
        sweep.run(small(), progress=False, folder=tmp_path, chunk_size=6)


def test_a_folder_of_the_same_run_resumes_in_its_own_chunk_size(tmp_path):
    full = finished_run(tmp_path)
    again, summary = sweep.run(small(), progress=False, folder=tmp_path)
    assert summary["chunks_computed"] == 0 and summary["chunk_size"] == 4
    np.testing.assert_array_equal(again["reward"].values, full["reward"].values)


def test_a_resumed_run_counts_its_speed_over_the_chunks_it_ran_alone(tmp_path):
    full, whole = sweep.run(small(), progress=False, folder=tmp_path, chunk_size=4)
    chunk_path(tmp_path, 2).unlink()            # 12 cells: chunks 0 and 1 stay, chunk 2 runs again
    _, resumed = sweep.run(small(), progress=False, folder=tmp_path)
    assert whole["env_steps_computed"] == whole["env_steps"]
    assert resumed["env_steps"] == whole["env_steps"]
    assert resumed["env_steps_computed"] == whole["env_steps"] // 3
    assert resumed["env_steps_per_s"] == pytest.approx(resumed["env_steps_computed"] / resumed["run_s"])


def test_chunks_without_a_manifest_are_refused(tmp_path):
    finished_run(tmp_path)
    (tmp_path / "manifest.json").unlink()
    with pytest.raises(RunFolderError, match="no manifest.json"):
        sweep.run(small(), progress=False, folder=tmp_path, chunk_size=4)


def test_overwrite_gives_the_numbers_of_a_fresh_run(tmp_path):
    finished_run(tmp_path / "old")
    other = small(beta=[0.0, 0.3, 1.0], alpha=[0.2, 0.01])
    fresh, _ = sweep.run(other, progress=False, chunk_size=4)
    replaced, summary = sweep.run(other, progress=False, folder=tmp_path / "old", chunk_size=4, overwrite=True)
    assert summary["chunks_computed"] == 3
    np.testing.assert_array_equal(replaced["reward"].values, fresh["reward"].values)
    assert not (tmp_path / "old" / "results.nc").exists()  # the old run's outputs are gone


def test_an_overwrite_stopped_before_its_first_chunk_leaves_only_the_new_run(tmp_path):
    finished_run(tmp_path)
    other = small(alpha=[0.2, 0.01])
    with pytest.raises(sweep.Interrupted):
        sweep.run(other, progress=False, folder=tmp_path, chunk_size=4, overwrite=True, should_stop=lambda: True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.toml", "manifest.json"]
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["config_hash"] == run_folder.run_identity(other.to_dict()).config_hash


def test_an_overwrite_that_fails_while_removing_writes_nothing_new_and_the_rest_is_refused(tmp_path, monkeypatch):
    finished_run(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    real, calls = os.replace, []

    def failing_replace(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise OSError("disk gone")
        real(src, dst)

    monkeypatch.setattr(run_folder.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk gone"):
        sweep.run(small(alpha=[0.2, 0.01]), progress=False, folder=tmp_path, chunk_size=4, overwrite=True)
    monkeypatch.setattr(run_folder.os, "replace", real)
    assert not (tmp_path / "manifest.json").exists()  # moved aside first: the rest cannot be resumed
    assert (tmp_path / "notes.txt").read_text() == "mine"
    with pytest.raises(RunFolderError):
        run_folder.refuse_used(tmp_path)
    with pytest.raises(RunFolderError):
        sweep.run(small(), progress=False, folder=tmp_path, chunk_size=4)
    run_folder.clear(tmp_path)  # a second overwrite finishes the job
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


@pytest.mark.parametrize("sets", [
    [],                                                   # the same grid
    pytest.param(["--set", "beta=[0,1]", "--set", "alpha=[0.05]"], marks=pytest.mark.slow),  # other labels
    pytest.param(["--set", "trials=3"], marks=pytest.mark.slow),             # another size
])
def test_cli_refuses_a_folder_that_holds_a_run_and_leaves_it_as_it_was(tmp_path, sets):
    finished_run(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    proc = cli("--set", "trials=2", "--set", "iterations=3", "--set", "episodes=3", "--set", "horizon=10",
               "--set", "figures=[]", "--set", "beta=[0,0.5,1]", "--set", "alpha=[0.1,0.01]", *sets,
               "--out", str(tmp_path))
    assert proc.returncode == 2
    assert "run folder error" in proc.stderr
    for way in (f"--resume {tmp_path}", "another --out", "--overwrite"):
        assert way in proc.stderr
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_cli_resume_refuses_a_folder_whose_config_differs_from_its_chunks(tmp_path):
    finished_run(tmp_path)
    toml = tmp_path / "config.toml"
    toml.write_text(toml.read_text().replace("trials = 2", "trials = 3"))
    proc = cli("--quiet", "--resume", str(tmp_path))
    assert proc.returncode == 2
    assert "trials: 2 in the folder, 3 here" in proc.stderr


def test_cli_overwrite_replaces_the_old_run_with_a_fresh_one(tmp_path):
    finished_run(tmp_path)
    proc = cli("--quiet", "--set", "trials=2", "--set", "iterations=3", "--set", "episodes=3", "--set", "horizon=10",
               "--set", "figures=[]", "--set", "beta=[0,1]", "--set", "alpha=[0.05]", "--out", str(tmp_path),
               "--overwrite")
    assert proc.returncode == 0, proc.stderr
    fresh, _ = sweep.run(small(beta=[0.0, 1.0], alpha=[0.05]), progress=False)
    on_disk = load_results(tmp_path)
    np.testing.assert_array_equal(on_disk["alpha"], [0.05])
    np.testing.assert_array_equal(on_disk["reward"].values, fresh["reward"].values)
