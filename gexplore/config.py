"""Experiment configs: frozen dataclasses loaded from TOML, validated at load time.

A config file holds top-level fields of :class:`Config` and one table per section:
``[env]`` (settings of the task named by ``task``) and one table named after the
learner (``[pg]``, ``[reps]``). Unknown keys, wrong types and out-of-range values
raise :class:`ConfigError` naming the field (``env.mass``, ``beta[2]``) and what is
allowed. Nothing is clipped. A config holds only what its learner uses: a top-level
field another learner reads (the learner's registered ``unused_fields``: e.g. ``horizon`` or
``alpha`` with learner ``"reps"``, which reads ``reps.horizon`` and has no step size) is an error, and
:meth:`Config.to_dict` (the ``config.toml`` / ``config.json`` of a run) leaves it out.

Every field is declared once, with its range, unit and a one-line doc
(:func:`gexplore.fields.field`): the checks and their messages come from that metadata,
as do the tables of ``docs/CONFIG.md`` (``python -m gexplore.config --fields``). A
field set where the chosen options never read it (``pg.beta_alpha`` without
``pg.learn_beta``) is an error naming when it is read.

Static fields (counts, shapes, names) are closed over when a grid is compiled; the
grid axes (``beta``, ``alpha``), ``seed`` and the section fields declared traced
(``pg.beta_alpha``; ``reps.epsilon`` and ``reps.dual_ridge`` given several values) are
traced, so grids that differ only in them share one compiled program.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.resources
import json
import math
import sys
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping

from gexplore import registry
from gexplore.errors import ConfigError
from gexplore.fields import ReadWhen, check_fields, check_read, config_markdown, field, grid_axis_fields
from gexplore.records.plots import FIGURES

# the shipped configs (package data of gexplore.configs; configs/ in the repository)
CONFIG_DIR = importlib.resources.files("gexplore.configs")
DEFAULT_CONFIG = CONFIG_DIR / "fig1a_linear_pg.toml"

def task_config_class(task: str):
    """The class of the ``[env]`` table of ``task`` (:mod:`gexplore.registry`)."""
    return registry.task(task).env_config_class()


def learner_config_class(learner: str, task: str | None = None):
    """The class of the ``[learner]`` section; ``task`` may name its own (:mod:`gexplore.registry`)."""
    return registry.learner_config_class(learner, task)


def learner_unused_fields(learner: str) -> Mapping[str, str]:
    """Top-level fields ``learner`` does not read -> where that setting lives instead."""
    return registry.learner(learner).unused_fields


def _fig2(cfg) -> bool:
    return bool({"fig2a", "fig2b"} & set(cfg.figures))


def _conditions(cfg) -> bool:
    return bool(getattr(getattr(cfg, cfg.learner, None), "conditions", ()))


# the Fig. 2 analysis of the pg learner (gexplore.pg.analysis): the spread of x under the
# initial policy with fig2a / fig2b, or per condition with pg.conditions; example paths with the former
_FIG2 = ReadWhen(lambda a, cfg: _fig2(cfg) and not _conditions(cfg), "fig2a or fig2b in figures (no pg.conditions)",
                 needs_config=True)
_FIG2_OR_CONDITIONS = ReadWhen(lambda a, cfg: _fig2(cfg) or _conditions(cfg),
                               "fig2a or fig2b in figures, or pg.conditions", needs_config=True)


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    """Exploration under the initial policy (Fig. 2).

    episodes: episodes per (beta, trial) for the standard deviation of x_t (Fig. 2b).
    example_betas: betas of the example trajectories (Fig. 2a); each must be in ``beta``.
      Unset: those of 0, 0.5 and 1 in ``beta`` (:meth:`examples`).
    example_paths: example trajectories drawn per beta.
    """

    episodes: int = field(100, low=1, read_when=_FIG2_OR_CONDITIONS,
                          doc="episodes per (beta, trial) for the standard deviation of x_t (Fig. 2b)")
    example_betas: tuple[float, ...] | None = field(None, low=0.0, high=1.0, read_when=_FIG2,
                                                    doc="betas of the example trajectories (Fig. 2a), each in beta; "
                                                        "unset: those of 0, 0.5 and 1 in beta")
    example_paths: int = field(5, low=1, read_when=_FIG2, doc="example trajectories drawn per beta (Fig. 2a)")

    def examples(self, beta) -> tuple[float, ...]:
        """The example betas: ``example_betas``, or if unset those of 0, 0.5 and 1 in the
        grid ``beta`` (its first value if it has none of them)."""
        if self.example_betas is not None:
            return tuple(self.example_betas)
        return tuple(b for b in (0.0, 0.5, 1.0) if b in beta) or (beta[0],)

    def validate(self, prefix: str = "analysis") -> None:
        check_fields(self, prefix)


@dataclasses.dataclass(frozen=True)
class Config:
    """One experiment: a grid over beta x alpha x trial of one learner on one task.

    experiment: name, used in file names and the summary.
    task / learner: registered names (:mod:`gexplore.registry`; ``task = "custom"`` is
      an env object handed to ``run(cfg, env=...)``, ``"brax:<name>"`` any env of
      brax's registry).
    seed: run seed; trial k's key is fold_in(PRNGKey(seed), k), the same for every
      grid cell (common random numbers across beta and alpha), so a cell's numbers
      do not depend on the grid it runs in.
    trials, iterations, episodes (per iteration), horizon (steps per episode).
    beta: coherence values in [0, 1] (Eq. 5); alpha: step sizes > 0.
    x64: run in float64 (``jax_enable_x64``).
    divergence_factor: an update has diverged while finite when |reward| (or the PG's
      |grad_norm|) exceeds this factor times its largest first-iteration magnitude in the
      run (> 1; ``inf``: no check). Diverged updates are counted in ``summary.json``'s
      ``health`` block and printed as a warning; the best step size is never a cell that
      diverged (:func:`gexplore.records.results.divergence`). Read from the recorded
      metrics after the run: no learner's numbers change.
    figures: figure names to draw (``gexplore.records.plots.FIGURES``).
    env, pg, reps, analysis: the sections (``[env]`` of the task's config class).
    sections: the section of a learner registered by third-party code, as one
      (name, section) pair; read as ``cfg.<name>`` and written as the table ``[<name>]``.
    """

    experiment: str = field("fig1a_linear_pg", doc="name, used in file names and the summary")
    task: str = field("point_mass", doc="a registered task (gexplore.registry), `custom`, `brax:<name>` or `playground:<name>`")
    learner: str = field("pg", doc="a registered learner: \"pg\", \"reps\", \"es\", \"ppo\" or one registered by third-party code")
    seed: int = field(0, low=0, doc="run seed; trial k's key is fold_in(PRNGKey(seed), k) in every cell")
    trials: int = field(20, low=1, doc="trials per grid cell")
    iterations: int = field(15, low=1, doc="learning iterations")
    episodes: int = field(7, low=1, doc="episodes per iteration")
    horizon: int = field(50, low=1, unit="steps", doc="steps per episode")
    beta: tuple[float, ...] = field((0.0, 0.1, 0.3, 0.5, 0.7, 1.0), low=0.0, high=1.0, length=(1, None),
                                    doc="coherence values (Eq. 5); a grid axis")
    alpha: tuple[float, ...] = field((0.1, 0.03, 0.01, 0.003, 0.001), low=0.0, low_open=True, length=(1, None),
                                     doc="step sizes; a grid axis")
    x64: bool = field(False, doc="run in float64 (jax_enable_x64)")
    divergence_factor: float = field(1e3, low=1.0, low_open=True, finite=False,
                                     doc="an update diverged where |reward| or |grad_norm| exceeds this times the "
                                         "first iteration's largest (inf: no check; read after the run)")
    figures: tuple[str, ...] = field(("fig1a", "fig2a", "fig2b"), choices=tuple(sorted(FIGURES)),
                                     doc="figures to draw (gexplore.records.plots.FIGURES)")
    env: Any = None
    pg: Any = None
    reps: Any = None
    analysis: AnalysisConfig = AnalysisConfig()
    sections: tuple[tuple[str, Any], ...] = ()

    def __getattr__(self, name):
        # the section of a learner registered by third-party code (no field of its own)
        for key, value in object.__getattribute__(self, "sections"):
            if key == name:
                return value
        raise AttributeError(f"{type(self).__name__} has no field or section {name!r}")

    def validate(self) -> None:
        if not self.experiment or not isinstance(self.experiment, str):
            raise ConfigError("experiment must be a non-empty string")
        task_config_class(self.task)
        learner_config_class(self.learner, self.task)
        if self.learner in RESERVED_NAMES:
            raise ConfigError(f"learner: the name {self.learner!r} is a field of the config; register the learner "
                              "under another name")
        defaults = Config()
        for name in learner_unused_fields(self.learner):
            if getattr(self, name) != getattr(defaults, name):
                raise unused_field_error(self.learner, name, _to_plain(getattr(self, name)))
        check_fields(self, "")
        for section in ("env", self.learner, "analysis"):
            value = getattr(self, section)
            try:
                value.validate(section)
            except ConfigError:
                raise
            except ValueError as err:
                raise ConfigError(str(err)) from None
            if dataclasses.is_dataclass(value):
                check_read(value, section, self)
        task_check = registry.task(self.task).learner_section_check(self.learner)
        if task_check is not None:
            try:
                task_check(getattr(self, self.learner), self.learner)
            except ConfigError:
                raise
            except ValueError as err:
                raise ConfigError(str(err)) from None
        conditions = getattr(getattr(self, self.learner), "conditions", ())
        if conditions and {"fig2a", "fig2b", "fig1a", "landscape"} & set(self.figures):
            raise ConfigError("figures: fig1a, fig2a, fig2b and landscape need a beta grid; "
                              f"with {self.learner}.conditions use fig1b")
        section = getattr(self, self.learner)
        learns = getattr(section, "learn_beta", False)
        if "learned_beta" in self.figures and not (learns or getattr(section, "fit_beta", False)):
            flag = "fit_beta" if hasattr(section, "fit_beta") else "learn_beta"
            raise ConfigError(f"figures: learned_beta needs {self.learner}.{flag} = true")
        if "landscape" in self.figures and learns:
            raise ConfigError(f"figures: landscape is the fixed-beta landscape; with {self.learner}.learn_beta "
                              "use fig1a or learned_beta")
        if "landscape" in self.figures and getattr(section, "fit_beta", False):
            raise ConfigError(f"figures: landscape is the fixed-beta landscape; leave {self.learner}.fit_beta false")
        axes = grid_axis_fields(section)
        if axes and {"landscape", "learned_beta"} & set(self.figures):
            raise ConfigError(f"figures: landscape and learned_beta draw one value of {self.learner}.{axes[0]}; "
                              f"with several values (a grid axis) draw the learning curves (e.g. fig3a)")
        missing = [b for b in self.analysis.examples(self.beta) if b not in self.beta]
        if missing and "fig2a" in self.figures:
            raise ConfigError(f"analysis.example_betas {missing} are not in beta {list(self.beta)}")

    def to_dict(self) -> dict:
        """The config as plain data (lists for tuples), holding only the fields its
        learner uses: none of the learner's ``unused_fields`` and no other learner's
        section. ``config_from_dict`` of it gives back an equal config (for task
        ``"custom"``, without the env object: the file records the env's class only)."""
        data = _to_plain(self)
        for name in learner_unused_fields(self.learner):
            data.pop(name, None)
        for other in registry.learner_names() + ["pg", "reps"]:
            if other != self.learner and data.get(other) is None:
                data.pop(other, None)
        for name, section in data.pop("sections"):
            data[name] = section
        return data

    def to_toml(self) -> str:
        """The TOML text of :meth:`to_dict` (a run's ``config.toml``); ``load_config`` of it
        gives back an equal config."""
        return to_toml(self.to_dict())


# names a learner may not take: fields of the config (its section would shadow one)
RESERVED_NAMES = frozenset(f.name for f in dataclasses.fields(Config)) - {"pg", "reps"}


def unused_field_error(learner: str, name: str, value) -> ConfigError:
    hint = learner_unused_fields(learner)[name]
    return ConfigError(f"{name} must be left out: it is unused by the {learner} learner ({hint}), got {value!r}")


def _to_plain(obj):
    if hasattr(obj, "to_table"):
        return obj.to_table()
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.metadata.get("runtime")}
    if isinstance(obj, tuple):
        return [_to_plain(v) for v in obj]
    return obj


# ------------------------------------------------------------------- conversion


def _toml_value(name: str, v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(f"{name}[{i}]", x) for i, x in enumerate(v)) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(f'{name}.{k}', x)}" for k, x in v.items() if x is not None) + "}"
    raise ConfigError(f"{name} must be a TOML value (bool, number, string, list, table), got {type(v).__name__} {v!r}")


def to_toml(data: Mapping[str, Any]) -> str:
    """A TOML text of a config mapping: top-level keys, then one table per section;
    lists of tables (``pg.conditions``) as inline tables. ``None`` (an unset optional
    field, whose default is ``None``) is left out."""
    lines, tables = [], []
    for key, value in data.items():
        if value is None:
            continue
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(key, value)}")
    for key, table in tables:
        lines.append(f"\n[{key}]")
        lines.extend(f"{k} = {_toml_value(f'{key}.{k}', v)}" for k, v in table.items() if v is not None)
    return "\n".join(lines) + "\n"


def _coerce(name: str, value, annotation):
    """Checks ``value`` against a field annotation and converts lists to tuples."""
    origin = typing.get_origin(annotation)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {type(value).__name__} {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {type(value).__name__} {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(annotation)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and args and args[0] is float:
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{name} must have {len(args)} entries, got {len(value)}")
        return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        errors = []
        for arg in typing.get_args(annotation):
            if arg is type(None):
                if value is None:
                    return None
                continue
            try:
                return _coerce(name, value, arg)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{name}: unsupported value {value!r}")
    if dataclasses.is_dataclass(annotation):
        return from_dict(annotation, value, name)
    return value


def from_dict(cls, data: Mapping[str, Any], prefix: str = ""):
    """Builds dataclass ``cls`` from a mapping, checking keys and types by field."""
    if hasattr(cls, "from_table"):
        return cls.from_table(data, prefix)
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or 'config'} must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls) if not f.metadata.get("runtime")}
    if cls is Config:
        fields.discard("sections")
    unknown = sorted(set(data) - fields)
    if unknown:
        where = f"[{prefix}]" if prefix else "the top level"
        hint = ""
        if prefix and "." not in prefix and unknown[0] in {f.name for f in dataclasses.fields(Config)}:
            hint = f" ({unknown[0]} is a top-level field: set it above the first table)"
        raise ConfigError(f"unknown key {unknown[0]!r} in {where}; allowed: {sorted(fields)}{hint}")
    kwargs = {}
    for key, value in data.items():
        name = f"{prefix}.{key}" if prefix else key
        kwargs[key] = _coerce(name, value, hints[key])
    return cls(**kwargs)


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """A validated :class:`Config` from a (TOML-shaped) mapping."""
    data = dict(data)
    task = data.get("task", Config.task)
    learner = data.get("learner", Config.learner)
    if not isinstance(task, str):
        raise ConfigError(f"task must be a string, got {task!r}")
    if not isinstance(learner, str):
        raise ConfigError(f"learner must be a string, got {learner!r}")
    env_cls = task_config_class(task)
    learner_cls = learner_config_class(learner, task)
    for name in learner_unused_fields(learner):
        if name in data:
            raise unused_field_error(learner, name, data[name])
    sections = {"env": env_cls, learner: learner_cls}
    built = {}
    for name, cls in sections.items():
        table = data.pop(name, {})
        if name == learner and isinstance(table, Mapping):
            # the task's defaults of the learner's section (the hand's [reps]), then the file's
            table = {**registry.task(task).learner_section_defaults(learner), **table}
        built[name] = from_dict(cls, table, name)
    for other in set(registry.learner_names()) - {learner}:
        if other in data:
            raise ConfigError(f"section [{other}] given but learner is {learner!r}")
    top = {k: v for k, v in data.items()}
    cfg = from_dict(Config, top)
    own = {f.name for f in dataclasses.fields(Config)}
    if learner not in own:  # a learner registered by third-party code
        built["sections"] = ((learner, built.pop(learner)),)
    cfg = dataclasses.replace(cfg, **built)
    cfg.validate()
    return cfg


def parse_value(text: str):
    """Parses a ``--set`` value as TOML (``0.5``, ``[0, 1]``, ``true``), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def split_override(item: str) -> tuple[list[str], Any]:
    """``"env.mass=2"`` -> (``["env", "mass"]``, 2.0): the dotted key and the parsed value."""
    if "=" not in item:
        raise ConfigError(f"--set expects key=value, got {item!r}")
    key, text = item.split("=", 1)
    return key.strip().split("."), parse_value(text.strip())


def switched_task(data: Mapping[str, Any], overrides: list[str]) -> str | None:
    """The task that ``overrides`` set (the last ``task=...``) if it is not the task of
    ``data`` (default: :class:`Config`'s); None when they switch no task."""
    tasks = [value for parts, value in map(split_override, overrides) if parts == ["task"]]
    if tasks and tasks[-1] != data.get("task", Config.task):
        return tasks[-1]
    return None


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Applies ``key=value`` overrides (dotted keys reach into sections) to a mapping.

    An override that switches the task (``task=brax:reacher``, to another task than
    ``data``'s) drops ``data``'s ``[env]`` table first: it configured the old task, so
    the new task's ``[env]`` starts from its defaults. ``env.*`` overrides, before or
    after the switch, still apply and are checked against the new task's settings.
    """
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    if switched_task(data, overrides) is not None:
        data.pop("env", None)
    for item in overrides:
        parts, value = split_override(item)
        key = ".".join(parts)
        target = data
        for part in parts[:-1]:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(f"--set {key}: {part} is not a section")
        target[parts[-1]] = value
    return data


def shipped_config(name: str):
    """The shipped config ``name`` (``"fig3a_balance"`` or ``"fig3a_balance.toml"``), found
    through ``importlib.resources`` so that it works from any directory and install."""
    name = name if name.endswith(".toml") else name + ".toml"
    path = CONFIG_DIR / name
    if not path.is_file():
        names = sorted(p.name[:-5] for p in CONFIG_DIR.iterdir() if p.name.endswith(".toml"))
        raise ConfigError(f"no shipped config {name!r}; shipped: {names}")
    return path


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> Config:
    """Loads, overrides and validates a TOML config (default: Fig. 1a).

    ``path`` is a file; a path that does not exist but names a shipped config
    (``fig3a_balance``, ``configs/fig3a_balance.toml``) loads that one (:func:`shipped_config`).
    ``overrides`` are :func:`apply_overrides`' (an override of ``task`` starts ``[env]``
    from the new task's defaults).
    """
    if path is None:
        path = DEFAULT_CONFIG
    elif not Path(path).exists() and Path(path).parent in (Path("."), Path("configs")):
        try:
            path = shipped_config(Path(path).name)
        except ConfigError as err:
            raise ConfigError(f"config file not found: {path} ({err})") from None
    else:
        path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return config_from_dict(apply_overrides(data, list(overrides)))


def make_config(**fields) -> Config:
    """A validated config from keyword fields; sections may be given as dicts."""
    return config_from_dict(fields)


def make_env(cfg: Config):
    """The brax ``Env`` of ``cfg.task`` built from ``cfg.env`` (:func:`gexplore.registry.make_env`)."""
    return registry.make_env(cfg)


# ------------------------------------------------------------------- docs

# the config tables of the docs, generated from the field metadata (gexplore.fields)
CONFIG_MD = Path(__file__).resolve().parent.parent / "docs" / "CONFIG.md"


def _defaults_text(task: str, learner: str) -> str:
    """The defaults ``task`` registers for ``learner``'s section, as TOML assignments."""
    items = registry.task(task).learner_section_defaults(learner).items()
    return ", ".join(f"`{k} = {_toml_value(k, list(v) if isinstance(v, tuple) else v)}`" for k, v in items)


def doc_sections() -> list[tuple[str, str, type, str | None]]:
    """The sections of ``docs/CONFIG.md``: (title, prefix, class, note) for the top level
    and the section classes of the built-in tasks and learners."""
    reps_any = "point_mass, custom, `brax:<name>` and `playground:<name>`"
    return [
        ("Top level", "", Config, "Keys above the first table. The reps learner reads no episodes, horizon, "
                                  "alpha or analysis (its [reps] section holds its own)."),
        ("[pg]", "pg", learner_config_class("pg"), "The policy-gradient learner (Sec. 2.1, 3.1); "
                                                    "[[pg.conditions]] tables: gexplore.pg.conditions."),
        ("[es]", "es", learner_config_class("es"), "Parameter-space ES over all the weights of an MLP policy, "
                                                    "the beta chain of Eq. 5 within the episode (gexplore.es)."),
        ("[analysis]", "analysis", AnalysisConfig, "The pg learner's exploration analysis under the initial "
                                                   "policy (Fig. 2)."),
        ("[reps]", "reps", learner_config_class("reps", "pendulum_balance"),
         "Generalized REPS (Sec. 2.2, 3.3, 3.5, 3.7): one table for every task, whose safeguards and solver "
         "settings mean the same on every task (gexplore.reps.config). Defaults: balancing (the pendulum tasks; "
         "bandwidths has 3 entries there). "
         f"On {reps_any} the task's defaults are {_defaults_text('point_mass', 'reps')} (gexplore.reps.any_env; "
         "bandwidths and d_init have 1 entry or one per observation entry, the policy is linear). "
         f"On tactile_hand (docs/HAND_REPS.md) they are {_defaults_text('tactile_hand', 'reps')}; there "
         "bandwidths has 2 entries, d_form is \"spherical\", sigma_scale is set and the rollout counts are "
         "multiples of 3 (gexplore.reps.hand.check_hand_section)."),
        ("[ppo]", "ppo", learner_config_class("ppo"), "PPO with the beta chain as its exploration "
         "(gexplore.ppo; docs/BEYOND.md, PPO with the beta chain). alpha is its Adam step size, episodes its "
         "parallel envs per iteration."),
        ("[env] of point_mass", "env", task_config_class("point_mass"), "Sec. 3.1."),
        ("[env] of pendulum_balance", "env", task_config_class("pendulum_balance"), "Sec. 3.3."),
        ("[env] of pendulum_swingup", "env", task_config_class("pendulum_swingup"), "Sec. 3.5."),
        ("[env] of tactile_hand", "env", task_config_class("tactile_hand"), "Sec. 3.7. Those that shape the "
         "recorded grips must equal the values grips.json was recorded with while strict_grips is true."),
    ]


def config_tables() -> str:
    """The text of ``docs/CONFIG.md`` (:func:`gexplore.fields.config_markdown`)."""
    return config_markdown(doc_sections())


def main(argv=None) -> int:
    """``python -m gexplore.config --fields [PATH]``: writes the config tables to PATH
    (default ``docs/CONFIG.md``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] != "--fields" or len(args) > 2:
        print("usage: python -m gexplore.config --fields [PATH]", file=sys.stderr)
        return 2
    path = Path(args[1]) if len(args) == 2 else CONFIG_MD
    path.write_text(config_tables())
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
