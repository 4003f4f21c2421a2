"""Config fields declared once: each field's range, unit, one-line doc, whether it is a
traced grid axis and when it is read, kept in its ``dataclasses.field`` metadata.

From that metadata come the checks of every config section (:func:`check_fields`), their
error messages (``pg.param_std must be a finite number > 0, got -1.0``), the fields a
learner traces (:func:`traced_fields`) and the config tables of ``docs/CONFIG.md``
(:func:`markdown_table`; ``python -m gexplore.config --fields`` writes the file). A section
class declares its fields with :func:`field` and calls ``check_fields(self, prefix)``
in its ``validate``; rules between fields that metadata cannot say stay explicit code
there.

A field that the chosen options never read (an *inert* field, e.g. ``pg.beta_alpha``
without ``pg.learn_beta``) is an error when it is set to anything but its default:
its ``read_when`` (a :class:`ReadWhen`) says when it is read.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from typing import Any, Callable

from gexplore.errors import ConfigError

__all__ = ["ReadWhen", "field", "check_fields", "check_read", "read_when_true", "read_when_unset",
           "read_when_equal", "traced_fields", "grid_axis_fields", "hyper_fields", "field_values", "one_value", "range_text", "markdown_table",
           "config_markdown"]

MISSING = dataclasses.MISSING


@dataclasses.dataclass(frozen=True)
class ReadWhen:
    """When a field is read.

    test: ``test(section, config) -> bool``, True where the chosen options read the field;
      ``config`` is the whole experiment config, or None where a section is validated alone.
    text: the condition for messages and docs, ``{prefix}`` standing for the section's
      name (``"{prefix}.learn_beta = true"``).
    needs_config: the test reads ``config`` (then it runs only where a config is given:
      :meth:`gexplore.config.Config.validate`).
    """

    test: Callable[[Any, Any], bool]
    text: str
    needs_config: bool = False


def read_when_true(name: str) -> ReadWhen:
    """Read only while the section's bool field ``name`` is true."""
    return ReadWhen(lambda s, c: bool(getattr(s, name)), f"{{prefix}}.{name} = true")


def read_when_unset(name: str) -> ReadWhen:
    """Read only while the section's optional field ``name`` is unset (None)."""
    return ReadWhen(lambda s, c: getattr(s, name) is None, f"{{prefix}}.{name} unset")


def read_when_equal(name: str, value) -> ReadWhen:
    """Read only while the section's field ``name`` equals ``value``."""
    shown = f'"{value}"' if isinstance(value, str) else repr(value)
    return ReadWhen(lambda s, c: getattr(s, name) == value, f"{{prefix}}.{name} = {shown}")


def field(default=MISSING, *, doc: str, unit: str | None = None, low: float | None = None,
          high: float | None = None, low_open: bool = False, high_open: bool = False, integer: bool = False,
          choices: tuple | None = None, length: int | tuple[int, int | None] | None = None,
          traced: bool | str = False, read_when: ReadWhen | None = None, finite: bool = True,
          default_factory=MISSING, **extra):
    """A dataclass field with its metadata.

    doc: one line for the docs table. unit: its unit (``"rad"``, ``"s"``), or None.
    low, high: bounds of the value (of each entry of a list), closed unless ``low_open``
      / ``high_open``. integer: an int field (implied by an ``int`` annotation).
    choices: the allowed values of a string (or any) field.
    length: the entries a list must have: n, or (at least, at most) with None for any.
    traced: a float hyper-parameter the learner reads from its traced ``hyper`` (a grid
      axis compiled once for all its values), not from the static config.
    read_when: when the chosen options read it (:class:`ReadWhen`); None: always.
    finite: numbers must be finite (the default).
    extra: further metadata entries (e.g. ``runtime=True``: never written to a file).
    """
    metadata = dict(doc=doc, unit=unit, low=low, high=high, low_open=low_open, high_open=high_open,
                    integer=integer, choices=None if choices is None else tuple(choices), length=length,
                    traced=traced, read_when=read_when, finite=finite, **extra)
    kwargs = {"default": default} if default_factory is MISSING else {"default_factory": default_factory}
    return dataclasses.field(metadata=metadata, **kwargs)


# ------------------------------------------------------------------- kinds


def _kind(annotation) -> tuple[str, bool, bool]:
    """(kind, optional, listed) of an annotation: kind one of "bool", "int", "float", "str",
    "other"; optional: None allowed; listed: a tuple (each entry of that kind) or a scalar
    or tuple (``float | tuple[float, ...]``)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        optional = len(args) < len(typing.get_args(annotation))
        kinds = [_kind(a) for a in args]
        listed = any(k[2] for k in kinds)
        kind = kinds[0][0] if len({k[0] for k in kinds}) == 1 else "other"
        return kind, optional, listed
    if origin is tuple:
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        kinds = {_kind(a)[0] for a in args}
        return (kinds.pop() if len(kinds) == 1 else "other"), False, True
    for kind in (bool, int, float, str):
        if annotation is kind:
            return kind.__name__, False, False
    return "other", False, False


def _hints(cls) -> dict:
    return typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))


def _number(meta) -> bool:
    return any(meta.get(k) is not None for k in ("low", "high")) or meta.get("integer")


def range_text(meta, kind: str = "float") -> str:
    """The allowed values of a field in short form: ``"> 0"``, ``"[0, 1)"``, ``"integer >= 1"``,
    ``"one of 'a', 'b'"``; "" where any value of its type is allowed."""
    if meta.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    low, high = meta.get("low"), meta.get("high")
    integer = meta.get("integer") or kind == "int"
    if low is not None and high is not None:
        text = f"{'(' if meta['low_open'] else '['}{low:g}, {high:g}{')' if meta['high_open'] else ']'}"
    elif low is not None:
        text = f"{'>' if meta['low_open'] else '>='} {low:g}"
    elif high is not None:
        text = f"{'<' if meta['high_open'] else '<='} {high:g}"
    else:
        text = "finite" if kind == "float" and meta.get("finite", True) else ""
    if integer and text != "finite":
        return f"integer in {text}" if low is not None and high is not None else f"integer {text}".strip()
    return text


def _allowed(meta, kind: str) -> str:
    """What a value must be, for messages: "a finite number > 0", "a number in [0, 1)"."""
    low, high = meta.get("low"), meta.get("high")
    text = range_text(meta, kind)
    if meta.get("choices") is not None:
        return text
    if meta.get("integer") or kind == "int":
        return f"an {text}"
    if low is not None and high is not None:
        return f"a number in {text}"
    if low is None and high is None:
        return "a finite number" if meta.get("finite", True) else "a number"
    return f"a finite number {text}" if meta.get("finite", True) else f"a number {text}"


def _fails(meta, kind: str, value) -> bool:
    """Whether one (scalar) value lies outside the field's range or type."""
    if meta.get("choices") is not None:
        return value not in meta["choices"]
    if kind == "bool":
        return not isinstance(value, bool)
    if kind == "str":
        return not isinstance(value, str)
    if kind not in ("int", "float") and not _number(meta):
        return False
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return True
    if (meta.get("integer") or kind == "int") and not isinstance(value, int):
        return True
    if math.isnan(value) or (meta.get("finite", True) and not math.isfinite(value)):
        return True
    low, high = meta.get("low"), meta.get("high")
    if low is not None and (value <= low if meta["low_open"] else value < low):
        return True
    if high is not None and (value >= high if meta["high_open"] else value > high):
        return True
    return False


def _length_text(length) -> str:
    if isinstance(length, int):
        return f"{length} entries"
    lo, hi = length
    if hi is None:
        return f"at least {lo} entr{'y' if lo == 1 else 'ies'}"
    return f"{lo} to {hi} entries"


def _length_fails(length, n: int) -> bool:
    if length is None:
        return False
    if isinstance(length, int):
        return n != length
    lo, hi = length
    return n < lo or (hi is not None and n > hi)


# ------------------------------------------------------------------- checks


def check_fields(obj, prefix: str, config=None) -> None:
    """Checks every field of the dataclass ``obj`` against its metadata (:func:`field`),
    then that no field is set where the chosen options never read it (:func:`check_read`).

    Raises :class:`~gexplore.errors.ConfigError` naming ``<prefix>.<field>`` (``<prefix>.<field>[i]``
    for an entry of a list) and what is allowed. Fields without metadata are not checked.
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        meta = f.metadata
        if "doc" not in meta:
            continue
        name = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name)
        kind, optional, listed = _kind(hints[f.name])
        if value is None and optional:
            continue
        allowed = _allowed(meta, kind)
        if listed and isinstance(value, (tuple, list)):
            if _length_fails(meta.get("length"), len(value)):
                what = f"each {allowed}" if allowed else ""
                raise ConfigError(f"{name} must have {_length_text(meta['length'])}{', ' + what if what else ''}, "
                                  f"got {_plain(value)!r}")
            for i, v in enumerate(value):
                if _fails(meta, kind, v):
                    raise ConfigError(f"{name}[{i}] must be {allowed}, got {v!r}")
            continue
        if listed and typing.get_origin(hints[f.name]) is tuple:
            raise ConfigError(f"{name} must be a list{' of ' + allowed.replace('a ', '', 1) + 's' if allowed else ''}, "
                              f"got {value!r}")
        if _fails(meta, kind, value):
            if kind == "bool":
                allowed = "true or false"
            elif optional:
                allowed = f"unset or {allowed}"
            raise ConfigError(f"{name} must be {allowed}, got {value!r}")
    check_read(obj, prefix, config)


def check_read(obj, prefix: str, config=None) -> None:
    """Raises a :class:`ConfigError` for the first field of ``obj`` that differs from its
    default where its ``read_when`` says that the chosen options do not read it.
    Fields whose rule needs the whole config are checked only where ``config`` is given."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("read_when")
        if rule is None or (rule.needs_config and config is None):
            continue
        value = getattr(obj, f.name)
        if value == _default(f) or rule.test(obj, config):
            continue
        name = f"{prefix}.{f.name}" if prefix else f.name
        where = rule.text.replace("{prefix}", prefix).replace(" .", " ").lstrip(".")
        raise ConfigError(f"{name} is read only with {where}; leave it out (or at its default "
                          f"{_shown(_default(f))}), got {_shown(value)}")


def _default(f: dataclasses.Field):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def _shown(value) -> str:
    """A value as it is written in TOML: true, "text", [1.0, 2.0]."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return repr(value)


def _plain(value):
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


# ------------------------------------------------------------------- traced fields


def traced_fields(cls) -> tuple[str, ...]:
    """The fields of a section class declared ``traced`` (() for a class that is not a
    dataclass): float hyper-parameters that can be traced grid axes."""
    if not dataclasses.is_dataclass(cls):
        return ()
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("traced"))


def grid_axis_fields(obj) -> tuple[str, ...]:
    """The fields of ``obj`` declared ``traced="axis"`` that list several values: the grid
    axes they add beyond those of its learner."""
    if not dataclasses.is_dataclass(obj):
        return ()
    return tuple(f.name for f in dataclasses.fields(obj)
                 if f.metadata.get("traced") == "axis" and len(field_values(obj, f.name)) > 1)


def hyper_fields(obj) -> dict[str, tuple]:
    """The traced fields that the learner reads from ``hyper`` for the section ``obj``,
    name -> values: those declared ``traced=True``, and those declared ``"axis"`` that
    list several values. These are blanked in the key of the compiled-program cache;
    every other field is static."""
    if not dataclasses.is_dataclass(obj):
        return {}
    out = {}
    for f in dataclasses.fields(obj):
        kind = f.metadata.get("traced")
        if kind is True or (kind == "axis" and len(field_values(obj, f.name)) > 1):
            out[f.name] = field_values(obj, f.name)
    return out


def field_values(obj, name: str) -> tuple:
    """The values of a traced field: a list as a tuple, one number as a 1-tuple."""
    value = getattr(obj, name)
    return tuple(value) if isinstance(value, (tuple, list)) else (value,)


def one_value(obj, name: str, prefix: str = "reps"):
    """The single value of a traced field; a :class:`ConfigError` if it lists several
    (then it is a grid axis and its value comes from ``hyper``)."""
    values = field_values(obj, name)
    if len(values) != 1:
        raise ConfigError(f"{prefix}.{name} lists {len(values)} values {list(values)}: a grid axis, whose value "
                          f"each cell gets from its hyper-parameters")
    return values[0]


# ------------------------------------------------------------------- docs


def _type_text(annotation) -> str:
    kind, optional, listed = _kind(annotation)
    origin = typing.get_origin(annotation)
    union = origin in (typing.Union, types.UnionType)
    scalar_too = union and any(typing.get_origin(a) is not tuple and a is not type(None)
                               for a in typing.get_args(annotation))
    base = {"bool": "bool", "int": "int", "float": "float", "str": "string"}.get(kind, "table")
    if listed:
        tup = next((a for a in ([annotation] if origin is tuple else typing.get_args(annotation))
                    if typing.get_origin(a) is tuple), None)
        args = typing.get_args(tup) if tup is not None else ()
        fixed = args and args[-1] is not Ellipsis
        text = f"{len(args)} x {base}" if fixed else f"list of {base}"
        if scalar_too:
            text = f"{base} or {text}"
    else:
        text = base
    return f"{text} or unset" if optional else text


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _default_text(f) -> str:
    value = _default(f)
    if value is MISSING:
        return "required"
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_default_text_value(v) for v in value) + "]"
    return _default_text_value(value)


def _default_text_value(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return f'"{v}"' if isinstance(v, str) else str(v)


def markdown_table(cls, prefix: str) -> str:
    """The Markdown table of a section class: one row per documented field with its type,
    default, range, unit, whether it is traced, when it is read and its doc line."""
    hints = _hints(cls)
    rows = ["| field | type | default | range | unit | traced | read when | doc |",
            "|---|---|---|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if "doc" not in meta:
            continue
        kind = _kind(hints[f.name])[0]
        rng = range_text(meta, kind)
        scalar_too = _kind(hints[f.name])[2] and typing.get_origin(hints[f.name]) is not tuple
        if meta.get("length") is not None and not scalar_too:
            rng = f"{_length_text(meta['length'])}{', each ' + rng if rng else ''}"
        rule = meta.get("read_when")
        read = "always" if rule is None else rule.text.replace("{prefix}", prefix).lstrip(".")
        name = f"{prefix}.{f.name}" if prefix else f.name
        cells = [f"`{name}`", _type_text(hints[f.name]), f"`{_default_text(f)}`", rng, meta.get("unit") or "",
                 {True: "yes", "axis": "a list"}.get(meta.get("traced"), ""), read, meta["doc"]]
        rows.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(rows) + "\n"


def config_markdown(sections) -> str:
    """The text of ``docs/CONFIG.md`` from ``sections``, (title, prefix, class, note) rows."""
    parts = ["# Config fields\n\n",
             "Generated by `python -m gexplore.config --fields` from the field metadata of the config classes\n"
             "(`gexplore/fields.py`); do not edit by hand: `tests/test_fields.py` fails when this file\n"
             "is not what the generator writes. Each table is one section of a TOML config: the\n"
             "top-level keys, then `[pg]`, `[analysis]`, `[reps]` per task and `[env]` per task.\n"
             "*range* applies to every entry of a list. *traced*: yes, a grid axis compiled once for all\n"
             "its values; a list, given a list of several values the field is a grid axis compiled once\n"
             "for all of them (one value is a constant of the program). *read when* says which options\n"
             "read the field: set anywhere else to a value other than its default, it is an error.\n"]
    for title, prefix, cls, note in sections:
        parts.append(f"\n## {title}\n")
        if note:
            parts.append(f"\n{note}\n")
        parts.append("\n" + markdown_table(cls, prefix))
    return "".join(parts)
