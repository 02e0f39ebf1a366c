"""Command-line options generated from dataclass fields, so that each default is stated once.

:func:`add_options` adds ``--field-name`` for the fields of a settings dataclass: the field's type
reads the text (:func:`dualwarp.config.convert`: ints, floats, ``none`` where None is allowed,
comma-separated lists, JSON objects), its default is the field's and its help text the field's
docstring, units included (``... [m]``), and the default. :func:`options_of` reads the
values back as the dataclass's keyword arguments. :func:`add_config_options` lists every field of
a nested configuration (``dualwarp pipeline``) as ``--stage.field VALUE`` with each preset's value.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Iterable, Mapping
from typing import Any

from dualwarp.config import ConfigError, convert, field_help, hints, plain, type_name, unwrap_optional

__all__ = ["CONFIG_DEST", "add_config_options", "add_options", "build", "config_overrides", "options_of",
           "show"]

CONFIG_DEST = "config:"
"""Prefix of the ``dest`` of the options of :func:`add_config_options` (the rest: the dotted field)."""


def show(value: Any) -> str:
    """A value as one would type it on the command line."""
    if value is None:
        return "none"
    if value == "":
        return '""'
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (tuple, list)):
        return ",".join(show(v) for v in value) if value else "[]"
    if isinstance(value, dict):
        return json.dumps(value)
    if dataclasses.is_dataclass(value):
        return json.dumps(dataclasses.asdict(value))
    return str(value)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _reader(hint: Any, f: dataclasses.Field, option: str):
    def read(text: str) -> Any:
        try:
            return convert(text, hint, option, f)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(f"{e.reason} (got {text!r})") from None

    read.__name__ = type_name(hint)
    return read


def _metavar(hint: Any, f: dataclasses.Field) -> str:
    allowed = f.metadata.get("choices")
    if allowed:
        return "{" + ",".join(map(str, allowed)) + "}"
    name = type_name(hint).split(" or ")[0].split(" of ")[0]
    return "JSON" if name.startswith("JSON") else name.upper()


def _help(text: str) -> str:
    return text.replace("%", "%%")  # argparse formats help texts with %


def _selected(cls: type, only: Iterable[str] | None, skip: Iterable[str]) -> list[dataclasses.Field]:
    only, skip = (set(only) if only is not None else None), set(skip)
    names = {f.name for f in dataclasses.fields(cls)}
    wrong = (only or set()) | skip
    if wrong - names:
        raise ValueError(f"{cls.__name__} has no fields {sorted(wrong - names)}")
    return [f for f in dataclasses.fields(cls) if f.name not in skip and (only is None or f.name in only)]


def add_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    only: Iterable[str] | None = None,
    skip: Iterable[str] = (),
    defaults: Mapping[str, Any] | None = None,
    default_help: Mapping[str, str] | None = None,
    flags: Mapping[str, str] | None = None,
) -> None:
    """Add an option for each field of dataclass ``cls`` (``dest``: the field name).

    A ``bool`` field is a switch: ``--name`` when it defaults to False, ``--no-name`` when it
    defaults to True.

    Args:
        parser: a parser or an argument group.
        cls: the dataclass.
        only: the fields to add (default: all).
        skip: fields left out (set by the command in another way).
        defaults: values replacing fields' defaults (e.g. None where the command chooses by device).
        default_help: what such a default means, for the help text (instead of the value).
        flags: option names other than ``--field-name`` (existing flags).
    """
    defaults, default_help, flags = dict(defaults or {}), dict(default_help or {}), dict(flags or {})
    for f in _selected(cls, only, skip):
        hint = hints(cls)[f.name]
        default = defaults.get(f.name, _default(f))
        doc = field_help(cls, f.name)
        if hint is bool:
            flag = flags.get(f.name) or _flag(("no_" if default else "") + f.name)
            parser.add_argument(flag, dest=f.name, action="store_false" if default else "store_true",
                                default=default, help=_help(f"Off: {doc} (default: on)" if default else doc))
            continue
        flag = flags.get(f.name) or _flag(f.name)
        shown = default_help.get(f.name) or show(default)
        parser.add_argument(flag, dest=f.name, type=_reader(hint, f, flag), default=default,
                            metavar=_metavar(hint, f), help=_help(f"{doc} (default: {shown})"))


def options_of(args: argparse.Namespace, cls: type, *, only: Iterable[str] | None = None,
               skip: Iterable[str] = ()) -> dict[str, Any]:
    """The values of :func:`add_options`'s options of ``cls`` in ``args``, by field name."""
    return {f.name: getattr(args, f.name) for f in _selected(cls, only, skip) if hasattr(args, f.name)}


def build(parser: argparse.ArgumentParser, args: argparse.Namespace, cls: type, **kwargs: Any) -> Any:
    """The ``cls`` of :func:`add_options`'s options in ``args`` (``kwargs``: other fields), or
    ``parser.error`` (exit status 2) with the message of its own checks."""
    try:
        return cls(**options_of(args, cls, skip=kwargs), **kwargs)
    except ValueError as e:
        parser.error(str(e))


def _subfields(cls: type) -> bool:
    """Whether ``cls``'s fields can be listed with defaults (it has no required field)."""
    return all(f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
               for f in dataclasses.fields(cls))


def add_config_options(
    parser: argparse.ArgumentParser,
    cls: type,
    presets: Mapping[str, Any],
    *,
    skip: Iterable[str] = (),
) -> None:
    """Add ``--key VALUE`` for every field of nested configuration dataclass ``cls``: ``--seed``,
    ``--data.points``, ``--data.rl.prior-rounds``, ``--evaluate.proposal.first-points``, ...

    The options default to nothing (the preset's value stays); their help texts are the fields'
    docstrings and each preset's value. :func:`config_overrides` reads back what was given, as
    ``{"data.points": "64"}`` (the text, for :func:`dualwarp.config.set_path`). Fields a parent
    lists in its ``follows`` metadata are left out; top-level fields with ``set_by`` metadata too.

    Args:
        parser: the command's parser (stages go into argument groups).
        cls: the configuration dataclass.
        presets: name -> instance, shown in the help texts.
        skip: top-level fields left out.
    """
    top = parser.add_argument_group(f"{cls.__name__} (--KEY VALUE is --set KEY=VALUE)")
    _walk(parser, top, cls, "", dict(presets), set(skip))


def _walk(parser, group, cls: type, prefix: str, values: dict[str, Any], skip: set[str]) -> None:
    nested = []
    for f in dataclasses.fields(cls):
        if f.name in skip or (not prefix and f.metadata.get("set_by")):
            continue
        key = prefix + f.name
        hint = hints(cls)[f.name]
        inner, _ = unwrap_optional(hint)
        here = {p: (getattr(v, f.name) if v is not None else None) for p, v in values.items()}
        if dataclasses.is_dataclass(inner):
            if inner is not hint:  # optional: the whole section can be null
                _add(group, cls, f, key, hint, here, whole=True)
            nested.append((f, key, inner, here))
            continue
        _add(group, cls, f, key, hint, here)
        sub = f.metadata.get("fields_of")
        if sub is not None and _subfields(sub):
            defaults = sub()
            for g in dataclasses.fields(sub):
                vals = {p: (v or {}).get(g.name, getattr(defaults, g.name)) for p, v in here.items()}
                _add(group, sub, g, f"{key}.{g.name}", hints(sub)[g.name], vals)
    for f, key, inner, here in nested:
        doc = (inner.__doc__ or "").strip().split("\n\n")[0]
        sub = parser.add_argument_group(key, _help(plain(doc)))
        follows = set(f.metadata.get("follows", ()))
        _walk(parser, sub, inner, key + ".", here, follows)


def _add(group, cls: type, f: dataclasses.Field, key: str, hint: Any, values: Mapping[str, Any], *,
         whole: bool = False) -> None:
    flag = "--" + key.replace("_", "-")
    doc = field_help(cls, f.name)
    if whole:
        doc += f" A JSON object of its fields ({key}.* below), or none."
        values = {p: v for p, v in values.items() if v is None}
    shown = {p: show(v) for p, v in values.items()}
    if len(set(shown.values())) == 1:
        shown = {", ".join(shown): next(iter(shown.values()))}
    shown_text = "; ".join(f"{p}: {v}" for p, v in shown.items())
    metavar = "JSON" if whole else _metavar(hint, f)
    group.add_argument(flag, dest=CONFIG_DEST + key, default=argparse.SUPPRESS, metavar=metavar,
                       help=_help(f"{doc} ({shown_text})" if shown_text else doc))


def config_overrides(args: argparse.Namespace) -> dict[str, str]:
    """The options of :func:`add_config_options` given in ``args``: {dotted key: text}."""
    return {k[len(CONFIG_DEST):]: v for k, v in vars(args).items() if k.startswith(CONFIG_DEST)}
