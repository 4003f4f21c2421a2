"""The names a config's ``task`` and ``learner`` may take, and what each stands for.

A task is anything with the brax ``Env`` interface (``reset``, ``step``,
``observation_size``, ``action_size``); a learner turns a config into an
:class:`~gexplore.core.experiment.Experiment`. Third-party code adds its own without
editing gexplore, as with brax's ``envs.register_environment`` and MuJoCo
Playground's ``registry``::

    import gexplore
    gexplore.register_task("my_cart", make_env=MyCart, config_class=MyCartConfig)
    # then: task = "my_cart" in a TOML file, its [env] table a MyCartConfig

Names resolved here (:func:`task`, :func:`learner`):

* the built-in tasks ``point_mass``, ``pendulum_balance``, ``pendulum_swingup``,
  ``tactile_hand`` and the learners ``pg``, ``reps``, ``es`` and ``ppo``;
* ``custom``: the user's own env object, handed to ``gexplore.sweep.run(cfg, env=...)``
  or a learner's ``make_experiment(cfg, env=...)`` (:func:`bind_env`); its ``[env]``
  table only records the env's class;
* ``brax:<name>``: ``brax.envs.get_environment(name, **env)`` for any env of brax's
  registry, the ``[env]`` table its keyword arguments (e.g. ``backend = "mjx"``);
* ``playground:<name>``: ``mujoco_playground.registry.load(name, config_overrides=env)``,
  the ``[env]`` table its config overrides, ``impl = "jax"`` unless the table names
  ``impl`` (:class:`PlaygroundKwargs`).

The envs of the last two become absorbing at ``done`` (:class:`Absorbing`).
Registering only adds an entry to this module's dicts; module and class references
may be given as ``"module:attribute"`` strings, imported when first used, so the
built-in entries below import nothing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.resources
import io
import math
import sys
from typing import Any, Callable, Mapping

from gexplore.engine.xla_cpu import check as check_cpu_tuning
from gexplore.errors import ConfigError
from gexplore.fields import traced_fields

Ref = Any  # an object, or "module:attribute" naming one


# what mujoco.mjx prints to stdout when it is first imported without NVIDIA Warp (its
# optional GPU backend, which gexplore does not use): "Failed to import warp: No module
# named 'warp'" and the same of mujoco_warp; harmless, and dropped by :func:`quiet_warp`
WARP_MESSAGES = ("Failed to import warp:", "Failed to import mujoco_warp:")


@contextlib.contextmanager
def quiet_warp():
    """Drops mujoco.mjx's lines of :data:`WARP_MESSAGES` from what the block prints to
    stdout (the block imports modules that may import mujoco.mjx for the first time);
    everything else it prints is passed on when the block ends. ``sys.stdout`` is the
    caller's again afterwards; once mujoco.mjx's warp module is loaded, nothing is caught."""
    if "mujoco.mjx.warp" in sys.modules:
        yield
        return
    caught = io.StringIO()
    try:
        with contextlib.redirect_stdout(caught):
            yield
    finally:
        kept = [line for line in caught.getvalue().splitlines(keepends=True) if not line.startswith(WARP_MESSAGES)]
        if kept:
            sys.stdout.write("".join(kept))


def _resolve(ref: Ref):
    if isinstance(ref, str):
        module, _, name = ref.partition(":")
        with quiet_warp():
            obj = importlib.import_module(module)
        for part in name.split(".") if name else ():
            obj = getattr(obj, part)
        return obj
    return ref


@dataclasses.dataclass(frozen=True)
class Task:
    """A registered task.

    name: the config's ``task``.
    make_env: ``make_env(env_config) -> Env``, env_config an instance of ``config_class``.
    config_class: the class of the ``[env]`` table (a frozen dataclass with
      ``validate(prefix)``, or a class with ``from_table(data, prefix)``).
    learner_configs: learner name -> class of that learner's section on this task,
      where it differs from the learner's own (e.g. REPS on any env's observation).
    learner_experiments: learner name -> ``make_experiment(cfg, env=None)`` that
      builds that learner's experiment on this task instead of the learner's own.
    mjx: whether its rollouts step MuJoCo MJX (:func:`uses_mjx`).
    learner_defaults: learner name -> a mapping of the defaults this task gives fields
      of that learner's section (e.g. the hand's REPS settings,
      ``gexplore.reps.hand:HAND_DEFAULTS``); a config file's table overrides them.
    learner_checks: learner name -> ``check(section, prefix)``, raising ``ConfigError``
      for what this task needs of the section beyond its own ``validate`` (sizes, the
      forms it supports); run by :meth:`gexplore.config.Config.validate`.
    """

    name: str
    make_env: Ref
    config_class: Ref
    learner_configs: Mapping[str, Ref] = dataclasses.field(default_factory=dict)
    learner_experiments: Mapping[str, Ref] = dataclasses.field(default_factory=dict)
    mjx: bool = False
    learner_defaults: Mapping[str, Ref] = dataclasses.field(default_factory=dict)
    learner_checks: Mapping[str, Ref] = dataclasses.field(default_factory=dict)

    def env_config_class(self):
        return _resolve(self.config_class)

    def learner_config_class(self, learner: str):
        return _resolve(self.learner_configs[learner]) if learner in self.learner_configs else None

    def learner_section_defaults(self, learner: str) -> dict:
        """The defaults this task gives the fields of ``learner``'s section ({} if none)."""
        return dict(_resolve(self.learner_defaults[learner])) if learner in self.learner_defaults else {}

    def learner_section_check(self, learner: str):
        """This task's ``check(section, prefix)`` of ``learner``'s section, or None."""
        return _resolve(self.learner_checks[learner]) if learner in self.learner_checks else None


@dataclasses.dataclass(frozen=True)
class Learner:
    """A registered learner.

    name: the config's ``learner``; its section is the table of that name.
    make_experiment: ``make_experiment(cfg, env=None) -> Experiment`` for a full config;
      ``env`` (a brax ``Env``) replaces the one the config's task would build.
    config_class: the class of its section.
    unused_fields: top-level fields of the config it does not read -> where that
      setting lives instead; giving one is an error and ``Config.to_dict`` leaves them out.
    env_steps_per_iteration: ``f(cfg) -> int``, env steps one trial takes per iteration
      (None: ``episodes x horizon``).
    summary_fields: ``f(cfg, results) -> dict`` of extra ``summary.json`` entries, or None.
    summary_curves: names of the metrics that ``summary.json`` reports per iteration
      (mean over trials per value of the first grid axis, under ``per_iteration``).
    analysis: ``f(cfg, key, env) -> {name: DataArray}`` run once after the grid (e.g. the
      PG's Fig. 2), or None.
    max_action_size: the largest ``env.action_size`` its policies handle (None: any);
      :func:`make_experiment` refuses a larger env with a :class:`ConfigError`.
    cpu_tuning: the XLA CPU tunings its grid programs compile with
      (:data:`gexplore.engine.xla_cpu.TUNINGS`; ``GEXPLORE_XLA_CPU_TUNING`` overrides).
    cpu_chunk_cells: on a CPU, the most grid cells one chunk holds when the chunk size
      is chosen automatically: an int, or ``f(cfg) -> int`` (None: no cap;
      :meth:`cpu_cells`, :func:`gexplore.engine.chunks.chunk_plan`).

    Its traced fields (:attr:`traced_fields`) are declared on the fields of its section
    (``traced=True`` in their metadata, :func:`gexplore.fields.field`).
    """

    name: str
    make_experiment: Ref
    config_class: Ref
    unused_fields: Mapping[str, str] = dataclasses.field(default_factory=dict)
    env_steps_per_iteration: Ref = None
    summary_fields: Ref = None
    summary_curves: Ref = ()
    analysis: Ref = None
    max_action_size: int | None = None
    cpu_tuning: tuple[str, ...] = ("threefry",)
    cpu_chunk_cells: Ref = None

    def resolved(self, field: str):
        return _resolve(getattr(self, field))

    def cpu_cells(self, cfg) -> int | None:
        """``cpu_chunk_cells`` for ``cfg`` (None: no cap)."""
        cells = self.resolved("cpu_chunk_cells")
        return cells(cfg) if callable(cells) else cells

    @property
    def traced_fields(self) -> tuple[str, ...]:
        """The fields of its section that are traced hyper-parameters (grid axes compiled
        once for all their values): those its config class declares ``traced``."""
        return traced_fields(_resolve(self.config_class))


_TASKS: dict[str, Task] = {}
_LEARNERS: dict[str, Learner] = {}
# task prefix -> (make_env(name, env_kwargs), names(): the names it knows, or None, the class of its [env] table)
_FAMILIES: dict[str, tuple[Callable, Callable, type]] = {}


def register_task(name: str, make_env: Ref, config_class: Ref, *, learner_configs: Mapping[str, Ref] | None = None,
                  learner_experiments: Mapping[str, Ref] | None = None, mjx: bool = False,
                  learner_defaults: Mapping[str, Ref] | None = None,
                  learner_checks: Mapping[str, Ref] | None = None) -> Task:
    """Registers (or replaces) task ``name``; returns its :class:`Task` (fields there).
    Only this module's registry changes. ``name`` may not contain ``":"`` (the prefixes
    ``brax:`` and ``playground:`` are reserved)."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ConfigError(f"task name must be a non-empty string without ':', got {name!r}")
    spec = Task(name, make_env, config_class, dict(learner_configs or {}), dict(learner_experiments or {}), bool(mjx),
                dict(learner_defaults or {}), dict(learner_checks or {}))
    _TASKS[name] = spec
    return spec


def register_learner(name: str, make_experiment: Ref, config_class: Ref, *,
                     unused_fields: Mapping[str, str] | None = None, env_steps_per_iteration: Ref = None,
                     summary_fields: Ref = None, summary_curves: Ref = (),
                     analysis: Ref = None, max_action_size: int | None = None,
                     cpu_tuning: tuple[str, ...] = ("threefry",), cpu_chunk_cells: Ref = None) -> Learner:
    """Registers (or replaces) learner ``name``; returns its :class:`Learner` (fields there)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ConfigError(f"learner name must be a Python identifier (it names a config section), got {name!r}")
    try:
        cpu_tuning = check_cpu_tuning(cpu_tuning, f"learner {name!r} cpu_tuning")
    except ValueError as err:
        raise ConfigError(str(err)) from None
    spec = Learner(name, make_experiment, config_class, dict(unused_fields or {}), env_steps_per_iteration,
                   summary_fields, summary_curves if isinstance(summary_curves, str) else tuple(summary_curves),
                   analysis, max_action_size, cpu_tuning, cpu_chunk_cells)
    _LEARNERS[name] = spec
    return spec


def task_names() -> list[str]:
    """The registered task names, then the prefixed families (``brax:<name>``, ...)."""
    return sorted(_TASKS) + [f"{prefix}:<name>" for prefix in sorted(_FAMILIES)]


def learner_names() -> list[str]:
    return sorted(_LEARNERS)


def task(name: str) -> Task:
    """The :class:`Task` of a config's ``task``; a :class:`ConfigError` naming the field
    and listing the registered tasks when there is none."""
    if not isinstance(name, str):
        raise ConfigError(f"task must be a string, got {name!r}")
    if name in _TASKS:
        return _TASKS[name]
    prefix, sep, rest = name.partition(":")
    if sep and prefix in _FAMILIES:
        make, names, kwargs_class = _FAMILIES[prefix]
        known = names()
        if not rest or (known is not None and rest not in known):
            raise ConfigError(f"task {name!r}: {prefix} has no environment {rest!r}; "
                              f"{prefix}'s registry holds: {sorted(known) if known is not None else '?'}")
        return Task(name, lambda env_cfg, _make=make, _rest=rest: _make(_rest, env_cfg), kwargs_class,
                    learner_defaults={"reps": ANY_ENV_REPS}, learner_checks={"reps": REPS_CHECK})
    raise ConfigError(f"task must be a registered task, got {name!r}; registered: {task_names()}")


def learner(name: str) -> Learner:
    """The :class:`Learner` of a config's ``learner`` (ConfigError listing them if none)."""
    if not isinstance(name, str) or name not in _LEARNERS:
        raise ConfigError(f"learner must be a registered learner, got {name!r}; registered: {learner_names()}")
    return _LEARNERS[name]


def learner_config_class(learner_name: str, task_name: str | None = None):
    """The class of the ``[learner]`` section; the task may name its own."""
    spec = learner(learner_name)
    if task_name is not None:
        own = task(task_name).learner_config_class(learner_name)
        if own is not None:
            return own
    return _resolve(spec.config_class)


def uses_mjx(cfg) -> bool:
    """True for configs whose rollouts step MuJoCo MJX: a task registered with ``mjx``
    (the hand), a ``playground:`` task, or ``env.backend = "mjx"``."""
    if cfg.task.startswith("playground:") or (":" not in cfg.task and task(cfg.task).mjx):
        return True
    if isinstance(cfg.env, EnvKwargs):
        return cfg.env.get("backend") == "mjx"
    return getattr(cfg.env, "backend", None) == "mjx"


def make_env(cfg):
    """The brax ``Env`` of ``cfg.task`` built from ``cfg.env``."""
    return _resolve(task(cfg.task).make_env)(cfg.env)


def make_experiment(cfg, env=None):
    """The :class:`~gexplore.core.experiment.Experiment` of a full config: the task's own
    builder for this learner if it registered one, else the learner's, called as
    ``build(cfg, env=env)``. With ``env``, the config is first bound to it
    (:func:`bind_env`); without, the env is the task's (:func:`make_env`). An env with
    more actions than the learner's ``max_action_size`` is a :class:`ConfigError`."""
    if env is not None:
        cfg = bind_env(cfg, env)
    env = make_env(cfg)
    own = task(cfg.task).learner_experiments.get(cfg.learner)
    spec = learner(cfg.learner)
    if own is None and spec.max_action_size is not None and env.action_size > spec.max_action_size:
        raise ConfigError(f"task {cfg.task!r}: env.action_size is {env.action_size}; the {cfg.learner} learner's "
                          f"policies have at most {spec.max_action_size} action(s)")
    build = _resolve(own if own is not None else spec.make_experiment)
    return build(cfg, env=env)


# ------------------------------------------------------------ the user's own env


class _Identity:
    """Holds an object; equal only to a holder of the same object (so that two envs
    never share a compiled program, whatever their own ``__eq__``)."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other):
        return isinstance(other, _Identity) and other.obj is self.obj

    def __hash__(self):
        return id(self.obj)

    def __repr__(self):
        return f"<{type(self.obj).__name__} at {id(self.obj):#x}>"


@dataclasses.dataclass(frozen=True)
class GivenEnv:
    """The ``[env]`` of task ``"custom"``: an env object handed in from Python.

    env_class: ``"module.QualName"`` of that env: a record in the run's config.
    instance: the env itself (not written to any file); None in a config loaded from
      a file, which then needs ``env=`` again to run.
    """

    env_class: str = ""
    instance: Any = dataclasses.field(default=None, metadata={"runtime": True})

    def validate(self, prefix: str = "env") -> None:
        if not isinstance(self.env_class, str):
            raise ConfigError(f"{prefix}.env_class must be a string, got {self.env_class!r}")


def _given_env(env_cfg: GivenEnv):
    if env_cfg.instance is None:
        where = f" (a {env_cfg.env_class})" if env_cfg.env_class else ""
        raise ConfigError(f"task 'custom' runs an env object{where} handed in from Python: pass it as "
                          "gexplore.sweep.run(cfg, env=...) or make_experiment(cfg, env=...)")
    return env_cfg.instance.obj


def shipped_experiments() -> frozenset[str]:
    """The ``experiment`` names of the shipped configs (``configs/NAME.toml`` is
    experiment ``NAME``), the default config's among them."""
    try:
        files = importlib.resources.files("gexplore.configs").iterdir()
        return frozenset(f.name[: -len(".toml")] for f in files if f.name.endswith(".toml"))
    except ModuleNotFoundError:
        return frozenset()


def bind_env(cfg, env):
    """``cfg`` for the env object ``env``: task ``"custom"``, its ``[env]`` a
    :class:`GivenEnv` recording the env's class. The settings of the task ``cfg``
    named before (its ``[env]`` table) are dropped: they configured another env; the
    learner's section is kept as it is. An ``experiment`` named after a shipped config
    (the default's ``fig1a_linear_pg`` included, :func:`shipped_experiments`) named
    another task's run: it becomes ``custom_<env class>`` (``custom_Cart``); a name of
    the caller's own is kept."""
    if not (hasattr(env, "reset") and hasattr(env, "step")):
        raise ConfigError(f"env must be a brax Env (reset, step, observation_size, action_size), "
                          f"got {type(env).__name__}")
    if cfg.task == "custom" and isinstance(cfg.env, GivenEnv) and cfg.env.instance is not None \
            and cfg.env.instance.obj is env:
        return cfg
    name = f"{type(env).__module__}.{type(env).__qualname__}"
    experiment = f"custom_{type(env).__name__}" if cfg.experiment in shipped_experiments() else cfg.experiment
    return dataclasses.replace(cfg, experiment=experiment, task="custom",
                               env=GivenEnv(env_class=name, instance=_Identity(env)))


# ------------------------------------------------------- brax: and playground: tasks


class EnvKwargs:
    """The ``[env]`` table of a ``brax:`` or ``playground:`` task: keyword arguments
    passed through as they are (lists become tuples, so the config stays hashable)."""

    def __init__(self, items: Mapping[str, Any] = ()):
        self.items = tuple(sorted((str(k), _frozen(v)) for k, v in dict(items).items()))

    @classmethod
    def from_table(cls, data, prefix: str = "env") -> EnvKwargs:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{prefix} must be a table, got {type(data).__name__}")
        return cls(data)

    def to_table(self) -> dict:
        return {k: _thawed(v) for k, v in self.items}

    def kwargs(self) -> dict:
        return self.to_table()

    def get(self, name: str, default=None):
        return dict(self.items).get(name, default)

    def validate(self, prefix: str = "env") -> None:
        for k, v in self.items:
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{prefix}.{k} must be finite, got {v}")

    def __eq__(self, other):
        return isinstance(other, EnvKwargs) and other.items == self.items

    def __hash__(self):
        return hash(self.items)

    def __repr__(self):
        return f"EnvKwargs({dict(self.items)!r})"


def _frozen(v):
    if isinstance(v, (list, tuple)):
        return tuple(_frozen(x) for x in v)
    if isinstance(v, Mapping):
        return tuple(sorted((k, _frozen(x)) for k, x in v.items()))
    return v


def _thawed(v):
    return list(_thawed(x) for x in v) if isinstance(v, tuple) else v


class PlaygroundKwargs(EnvKwargs):
    """The ``[env]`` table of a ``playground:`` task: Playground's config overrides, with
    :data:`DEFAULTS` where the table does not name them, so the run's config records them.

    ``impl = "jax"``: the env steps MuJoCo MJX's JAX implementation, so its physics is
    part of the grid's one XLA program. Playground 0.2's DM Control Suite ports default
    to ``impl = "warp"`` (MuJoCo Warp, called from JAX as a foreign function; it needs
    NVIDIA Warp, and on a CPU it ran a 4-env iteration of ``CartpoleSwingup`` in about
    20 s, where MJX's takes well under one); ``impl = "warp"`` in the table selects it.
    """

    DEFAULTS = {"impl": "jax"}

    def __init__(self, items: Mapping[str, Any] = ()):
        super().__init__({**self.DEFAULTS, **dict(items)})


class Absorbing:
    """Wraps a brax ``Env`` whose ``done`` ends the episode in failure (brax's and
    Playground's envs: they do not reset themselves) into one with a fixed horizon:
    from the step that sets ``done`` on, the env stays in that state with reward 0,
    and ``done`` is never set. A learner with a fixed horizon or a reset mask then
    scores an early end as zeros for the rest of the horizon. ``info["absorbed"]``
    () is 1 from the ending step on. Shapes are those of the wrapped env.
    """

    # its ``done`` is never set: a rollout's mask cannot tell where the episode ended, so
    # learners report no episode length on it (gexplore.reps.learner)
    absorbs_done = True

    def __init__(self, env):
        self.env = env

    def reset(self, rng):
        import jax.numpy as jnp

        state = self.env.reset(rng)
        return state.replace(info={**state.info, "absorbed": jnp.zeros_like(state.reward)},
                             done=jnp.zeros_like(state.done))

    def step(self, state, action):
        import jax
        import jax.numpy as jnp

        nxt = self.env.step(state, action)
        before = state.info["absorbed"] > 0
        stay = state.replace(reward=jnp.zeros_like(nxt.reward))
        out = jax.tree.map(lambda old, new: jnp.where(before, old, new), stay, nxt)
        absorbed = jnp.maximum(state.info["absorbed"], (nxt.done > 0).astype(state.info["absorbed"].dtype))
        return out.replace(info={**out.info, "absorbed": absorbed}, done=jnp.zeros_like(nxt.done))

    @property
    def observation_size(self):
        # brax's Env.observation_size runs reset eagerly, op by op (for an MJX env hundreds
        # of small compiles, 10-25 s on 2 CPU cores); the shape of a traced reset is the same
        import jax

        obs = jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs
        return obs.shape[-1] if hasattr(obs, "shape") else self.env.observation_size

    @property
    def action_size(self):
        return self.env.action_size

    @property
    def backend(self):
        return getattr(self.env, "backend", None)

    def __getattr__(self, name):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


def _brax_env(name: str, env_cfg: EnvKwargs):
    with quiet_warp():
        import brax.envs

    try:
        env = brax.envs.get_environment(name, **env_cfg.kwargs())
    except TypeError as err:
        raise ConfigError(f"env: brax's {name!r} does not take these keyword arguments "
                          f"{env_cfg.kwargs()}: {err}") from None
    return Absorbing(env)


def _brax_names():
    with quiet_warp():
        import brax.envs

    return set(brax.envs._envs)  # brax keeps its registry in this dict (no public listing)


def _playground_env(name: str, env_cfg: EnvKwargs):
    try:
        with quiet_warp():
            from mujoco_playground import registry as pg_registry
    except ImportError as err:  # named: Playground may be installed without one of its dependencies (tqdm, lxml)
        raise ConfigError(f"task 'playground:...' needs MuJoCo Playground: pip install playground ({err})") from None
    overrides = env_cfg.kwargs() or None
    try:
        env = pg_registry.load(name, config_overrides=overrides)
    except (KeyError, AttributeError, ValueError) as err:
        raise ConfigError(f"env: playground's {name!r} with config overrides {overrides}: {err}") from None
    return Absorbing(env)


def _playground_names():
    try:
        with quiet_warp():
            from mujoco_playground import registry as pg_registry
    except ImportError as err:  # named: Playground may be installed without one of its dependencies (tqdm, lxml)
        raise ConfigError(f"task 'playground:...' needs MuJoCo Playground: pip install playground ({err})") from None
    return set(pg_registry.ALL_ENVS)


_FAMILIES["brax"] = (_brax_env, _brax_names, EnvKwargs)
_FAMILIES["playground"] = (_playground_env, _playground_names, PlaygroundKwargs)


# ------------------------------------------------------------------- built-ins

# REPS on any env: the defaults of its [reps] table, and the check of every task but the hand
ANY_ENV_REPS = "gexplore.reps.any_env:ANY_ENV_DEFAULTS"
REPS_CHECK = "gexplore.reps.any_env:check_features_section"

register_task("point_mass", "gexplore.envs.point_mass:PointMass", "gexplore.envs.point_mass:PointMassConfig",
              learner_defaults={"reps": ANY_ENV_REPS}, learner_checks={"reps": REPS_CHECK})
register_task("pendulum_balance", "gexplore.envs.pendulum:PendulumBalance", "gexplore.envs.pendulum:BalanceConfig",
              learner_checks={"reps": REPS_CHECK})
register_task("pendulum_swingup", "gexplore.envs.pendulum:PendulumSwingUp", "gexplore.envs.pendulum:SwingUpConfig",
              learner_checks={"reps": REPS_CHECK})
register_task("tactile_hand", "gexplore.envs.hand.env:ConfiguredTactileHand", "gexplore.envs.hand.env:HandConfig",
              learner_experiments={"reps": "gexplore.reps.hand:make_experiment"}, mjx=True,
              learner_defaults={"reps": "gexplore.reps.hand:HAND_DEFAULTS"},
              learner_checks={"reps": "gexplore.reps.hand:check_hand_section"})
register_task("custom", _given_env, GivenEnv, learner_defaults={"reps": ANY_ENV_REPS},
              learner_checks={"reps": REPS_CHECK})

register_learner(
    "pg", "gexplore.pg.experiment:make_experiment", "gexplore.pg.config:PGConfig",
    env_steps_per_iteration="gexplore.pg.learner:env_steps_per_iteration",
    summary_curves="gexplore.pg.learner:SUMMARY_CURVES",
    summary_fields="gexplore.pg.analysis:summary_fields", analysis="gexplore.pg.analysis:analysis",
    cpu_tuning=("threefry", "no_ynn"))
register_learner(
    "reps", "gexplore.reps.learner:make_experiment", "gexplore.reps.learner:REPSConfig",
    unused_fields={
        "episodes": "rollouts per iteration are reps.new_rollouts, reps.initial_rollouts at the start",
        "horizon": "the rollout length is reps.horizon",
        "alpha": "REPS has no step size; reps.epsilon bounds each update",
        "analysis": "the initial-policy analysis of Fig. 2 is run by the pg learner only",
    },
    env_steps_per_iteration="gexplore.reps.learner:env_steps_per_iteration",
    summary_curves="gexplore.reps.learner:SUMMARY_CURVES",
    # a program with per-cell solver loops (the dual's Newton steps, the D fit) waits in
    # every loop for its slowest cell; on a CPU REPS runs in chunks of about 7 cells per
    # device (Fig. 3a on 2 cores, docs/HISTORY.md items 10 and 13: chunks of 7 beat 14 and
    # the whole grid of 70; with the update's solver loops grouped by 7 inside any
    # program, gexplore.numerics.batching, the whole grid is as fast on Fig. 3a)
    cpu_chunk_cells=7)
register_learner(
    "es", "gexplore.es.learner:make_experiment", "gexplore.es.config:ESConfig",
    unused_fields={"analysis": "the initial-policy analysis of Fig. 2 is run by the pg learner only"},
    env_steps_per_iteration="gexplore.es.learner:env_steps_per_iteration",
    summary_curves="gexplore.es.learner:SUMMARY_CURVES")
register_learner(
    "ppo", "gexplore.ppo.learner:make_experiment", "gexplore.ppo.config:PPOConfig",
    unused_fields={"analysis": "the initial-policy analysis of Fig. 2 is run by the pg learner only"},
    env_steps_per_iteration="gexplore.ppo.learner:env_steps_per_iteration",
    summary_curves="gexplore.ppo.learner:SUMMARY_CURVES",
    # on a CPU a chunk's envs stay within ppo.learner.CPU_ENVS_PER_CHUNK
    cpu_chunk_cells="gexplore.ppo.learner:cpu_chunk_cells")
