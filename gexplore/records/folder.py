"""A run folder holds one run: which run its files belong to, and when a sweep may write there.

A run's identity (:func:`run_identity`) is the SHA-256 of its resolved config
(``config_hash``: ``Config.to_dict()`` as canonical JSON) and of its code version where
known (``code_hash``: gexplore's package version and git commit). The folder's
``manifest.json`` records both, with the config itself and the chunk size
(:func:`claim`), and every chunk file carries them with its index and cells
(:func:`chunk_tag`), so that no chunk of one run is ever read into another:

* a fresh run refuses a folder that holds any run's files (:func:`refuse_used`); the
  error says how to go on: ``--resume``, another ``--out``, or ``--overwrite``;
* a resumed run (or ``gexplore.sweep.run(cfg, folder=...)`` on a folder with a
  manifest) refuses a folder of another run, naming the config fields that differ
  (:func:`check_same_run`), and a chunk file of another run or chunk size
  (:func:`check_chunk`);
* ``--overwrite`` first moves every run file into ``.overwritten/`` inside the folder
  and deletes that (:func:`clear`); only then is anything new written, so that a crash
  in between leaves the old run's files (or part of them, refused like the whole) or an
  empty folder, never old files beside new ones.

Nothing is written into a folder before its run's config has validated and its
experiment has been built: :func:`claim` is called just before the first chunk runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from importlib import metadata
from pathlib import Path

import numpy as np

from gexplore.errors import ConfigError
from gexplore.records.outputs import git_commit, write_json
from gexplore.records.plots import FIGURES
from gexplore.records.results import LEGACY_RESULTS_FILE, RESULTS_FILE, SUMMARY_CSV

MANIFEST = "manifest.json"
CHUNKS = "chunks"
# where clear() moves a folder's run files before deleting them
TRASH = ".overwritten"
# the entries of a run folder that belong to its run (figures: FIGURES' names + ".png")
RUN_FILES = (MANIFEST, CHUNKS, TRASH, RESULTS_FILE, LEGACY_RESULTS_FILE, "summary.json", SUMMARY_CSV, "config.toml",
             "config.json", "provenance.json")
# the key under which a chunk file stores its chunk_tag (a JSON string)
RUN_TAG_KEY = "__run__"


class RunFolderError(ConfigError):
    """A run folder holds the files of another run (or of an unknown one)."""


@dataclasses.dataclass(frozen=True)
class RunIdentity:
    """What a run folder's files must agree on: the config and the code version."""

    config: dict
    config_hash: str
    code: dict
    code_hash: str


def digest(obj) -> str:
    """SHA-256 (hex, first 16 digits) of ``obj`` as canonical JSON (sorted keys)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def code_version() -> dict:
    """gexplore's package version and git commit, each None where unknown."""
    try:
        version = metadata.version("gexplore")
    except metadata.PackageNotFoundError:
        version = None
    return {"gexplore": version, "git_commit": git_commit()["commit"]}


def run_identity(config: dict, code: dict | None = None) -> RunIdentity:
    """The identity of a run of the resolved config ``config`` (``Config.to_dict()``)
    under ``code`` (default: :func:`code_version`)."""
    code = code_version() if code is None else code
    return RunIdentity(config, digest(config), code, digest(code))


def read_manifest(folder: Path) -> dict | None:
    path = Path(folder) / MANIFEST
    return json.loads(path.read_text()) if path.exists() else None


def run_entries(folder: Path) -> list[Path]:
    """The entries of ``folder`` that belong to a run, the manifest first ([] for a
    folder that does not exist)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    names = set(RUN_FILES) | {f"{name}.png" for name in FIGURES}
    found = [p for p in folder.iterdir() if p.name in names or p.name.endswith(".tmp")]
    return sorted(found, key=lambda p: (p.name != MANIFEST, p.name))


def refuse_used(folder: Path) -> None:
    """A :class:`RunFolderError` if ``folder`` holds any run's files."""
    entries = run_entries(folder)
    if entries:
        shown = ", ".join(p.name for p in entries[:5]) + (", ..." if len(entries) > 5 else "")
        raise RunFolderError(f"{folder} holds the files of a run ({shown}); to continue that run: --resume {folder}; "
                             f"to keep it: another --out; to replace it: --overwrite (removes its files first)")


def flat(data, prefix: str = "") -> dict:
    """A nested mapping as dotted keys (``{"env": {"mass": 1}}`` -> ``{"env.mass": 1}``)."""
    out = {}
    for key, value in data.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and value:
            out.update(flat(value, name))
        else:
            out[name] = value
    return out


def differences(old: dict, new: dict) -> list[str]:
    """The keys (dotted) whose values differ between two nested mappings, with both
    values: ``["trials: 2 in the folder, 3 here"]``."""
    a, b = flat(old), flat(new)
    missing = object()
    lines = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key, missing), b.get(key, missing)
        if va != vb:
            there = "unset" if va is missing else json.dumps(va)
            here = "unset" if vb is missing else json.dumps(vb)
            lines.append(f"{key}: {there} in the folder, {here} here")
    return lines


def check_same_run(folder: Path, identity: RunIdentity) -> dict | None:
    """The manifest of ``folder`` if its run is ``identity``'s, None if the folder holds
    no run's files; else a :class:`RunFolderError` naming what differs (the config
    fields, or the code version)."""
    manifest = read_manifest(folder)
    if manifest is None:
        entries = run_entries(folder)
        if entries:
            raise RunFolderError(f"{folder} holds run files ({', '.join(p.name for p in entries[:5])}) but no "
                                 f"{MANIFEST}: their run is unknown; use another folder, or overwrite it")
        return None
    if "config_hash" not in manifest:
        raise RunFolderError(f"{folder}/{MANIFEST} records no config hash (written by an older gexplore): its chunks "
                             "cannot be checked against this config; rerun with --overwrite or into another folder")
    if manifest["config_hash"] != identity.config_hash:
        lines = differences(manifest.get("config", {}), identity.config) or ["(the config hashes differ)"]
        raise RunFolderError(f"{folder} holds a run of another config: " + "; ".join(lines)
                             + "; use another folder, or overwrite it")
    if manifest.get("code_hash") != identity.code_hash:
        lines = differences(manifest.get("code", {}), identity.code) or ["(the code hashes differ)"]
        raise RunFolderError(f"{folder} holds a run of another code version: " + "; ".join(lines)
                             + "; resume it with that version, or rerun with --overwrite")
    return manifest


def clear(folder: Path) -> None:
    """Removes every run file of ``folder``: moves them into ``folder/.overwritten``
    (the manifest first), then deletes that. Other files stay."""
    folder = Path(folder)
    trash = folder / TRASH
    trash.mkdir(parents=True, exist_ok=True)
    for entry in run_entries(folder):
        if entry.name == TRASH:
            continue
        target = trash / entry.name
        if target.is_dir():
            shutil.rmtree(target)
        os.replace(entry, target)
    shutil.rmtree(trash)


def claim(folder: Path, identity: RunIdentity, config_toml: str, chunk_size: int, devices: int,
          experiment: str) -> None:
    """Makes ``folder`` the folder of ``identity``'s run: writes ``config.toml`` and then
    ``manifest.json`` (atomically) unless the manifest is already there (a resume)."""
    folder = Path(folder)
    if (folder / MANIFEST).exists():
        return
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(config_toml)
    write_json(folder / MANIFEST, {"experiment": experiment, "chunk_size": chunk_size, "devices": devices,
                                   "config_hash": identity.config_hash, "code_hash": identity.code_hash,
                                   "code": identity.code, "config": identity.config})


def chunk_tag(identity: RunIdentity, index: int, cells: tuple[int, int]) -> dict:
    """What a chunk file records of its run: the hashes, its index and its cells [lo, hi)."""
    return {"config_hash": identity.config_hash, "code_hash": identity.code_hash, "chunk": int(index),
            "cells": [int(cells[0]), int(cells[1])]}


def tagged(metrics: dict, tag: dict) -> dict:
    """``metrics`` with ``tag`` under :data:`RUN_TAG_KEY`, as a chunk file stores it."""
    return {**metrics, RUN_TAG_KEY: np.asarray(json.dumps(tag, sort_keys=True))}


def check_chunk(path: Path, stored: dict, expected: dict) -> dict:
    """The metrics of a loaded chunk file whose tag is ``expected``; a
    :class:`RunFolderError` naming the file and what differs otherwise."""
    metrics = dict(stored)
    raw = metrics.pop(RUN_TAG_KEY, None)
    if raw is None:
        raise RunFolderError(f"{path} carries no run tag (written by an older gexplore): it cannot be checked "
                             "against this config; rerun with --overwrite or into another folder")
    tag = json.loads(str(raw))
    if tag != expected:
        lines = differences(tag, expected)
        raise RunFolderError(f"{path} belongs to another run or chunking: " + "; ".join(lines))
    return metrics
