"""What a user can choose: the shipped configs and every config section's fields.

:func:`shipped_config_names` lists ``configs/*.toml`` (``--config NAME``);
:func:`field_listing` is what ``python -m gexplore.sweep --list-fields`` prints: every
section's fields with type and default, read from the config dataclasses. Each field's
meaning and range are in ``docs/CONFIG.md`` (:data:`FIELDS_DOC`).
"""

from __future__ import annotations

import dataclasses

from gexplore import registry
from gexplore.config import CONFIG_DIR, Config

__all__ = ["FIELDS_DOC", "SECTION_FIELDS", "field_listing", "shipped_config_names"]

# where every config field is described, with its range
FIELDS_DOC = "docs/CONFIG.md"


def shipped_config_names() -> list[str]:
    """The shipped configs' names (``configs/NAME.toml``), sorted."""
    return sorted(f.name[: -len(".toml")] for f in CONFIG_DIR.iterdir() if f.name.endswith(".toml"))


def _field_lines(cls, skip=()) -> list[str]:
    lines = []
    for f in dataclasses.fields(cls):
        if f.metadata.get("runtime") or f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else "(required)")
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        lines.append(f"  {f.name}: {kind} = {default!r}")
    return lines


def field_listing() -> str:
    """Every config section's fields with type and default, from the config dataclasses:
    the top level, ``[analysis]``, each learner's section and each task's ``[env]``
    (the sections a task gives a learner of its own are listed with their tasks)."""
    out = ["top level (Config)", *_field_lines(Config, SECTION_FIELDS)]
    out += ["", f"[analysis] ({type(Config().analysis).__name__})", *_field_lines(type(Config().analysis))]
    tasks = [t for t in registry.task_names() if ":" not in t and t != "custom"]
    for learner in registry.learner_names():
        by_class: dict = {}
        for t in tasks + ["custom", "brax:reacher"]:
            by_class.setdefault(registry.learner_config_class(learner, t), []).append(t)
        for cls, on in by_class.items():
            if dataclasses.is_dataclass(cls):
                names = [_SHOWN.get(t, t) for t in on]
                out += ["", f"[{learner}] ({cls.__name__}; tasks {', '.join(names)})", *_field_lines(cls)]
                for t in on:
                    given = registry.task(t).learner_section_defaults(learner)
                    if given:
                        out.append(f"  defaults on task {_SHOWN.get(t, t)}: "
                                   + ", ".join(f"{k} = {v!r}" for k, v in given.items()))
    for t in tasks:
        cls = registry.task(t).env_config_class()
        if dataclasses.is_dataclass(cls):
            out += ["", f"[env] of task {t} ({cls.__name__})", *_field_lines(cls)]
    out += ["", "brax:<name> and playground:<name>: [env] holds the env's own keyword arguments",
            f"each field's meaning and range: {FIELDS_DOC}"]
    return "\n".join(out)


# how the listing names the tasks that stand for many
_SHOWN = {"custom": "custom (an env object)", "brax:reacher": "brax:<name>, playground:<name>"}

# the fields of Config that are sections, listed under their own headings
SECTION_FIELDS = ("env", "pg", "reps", "analysis", "sections")
