"""Config rules: types, ranges, finiteness and known keys of a nested config.

A schema maps dotted keys to rules (:class:`Int`, :class:`Float`, :class:`Bool`, :class:`Str`,
:class:`Choice`, :class:`ListOf`) or to :class:`Kwargs` for a section of keyword arguments (its
keys must be parameters of the class it builds); :func:`validate_config` reports every unknown
key and bad value at once. :func:`rules_of` reads these rules from a schema dataclass (its
fields' types and ``metadata``, :mod:`csar_torchrl.schema`). The recipes' schemas are in
:mod:`csar_torchrl.experiments.config_validation`.

Examples:
    >>> from omegaconf import OmegaConf
    >>> schema = {"every": Int(1, doc="checkpoint period, steps"), "lr": Float(0, lo_open=True)}
    >>> validate_config(OmegaConf.create({"every": 50, "lr": 1e-3}), schema)
    >>> validate_config(OmegaConf.create({"every": 0, "lr": 1e-3}), schema)
    Traceback (most recent call last):
    ...
    csar_torchrl.experiments.config_rules.ConfigError: invalid config:
      every=0: must be an integer >= 1 (checkpoint period, steps)
"""

from __future__ import annotations

import abc
import dataclasses
import difflib
import inspect
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["Bool", "Choice", "ConfigError", "Float", "Int", "Kwargs", "ListOf", "Rule", "Str",
           "rules_of", "validate_config"]

_HYDRA_KEYS = ("_target_", "_convert_", "_partial_", "_recursive_", "_args_")


class ConfigError(ValueError):
    """A recipe config has unknown keys or values of the wrong type or out of range."""


def _show(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value)


def _kind(value: Any) -> str:
    """What a value of the wrong type is, for a message: ``"a string"``, ``"a section"``."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, Mapping):
        return "a section"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, float) and not math.isfinite(value):
        return "a non-finite number"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, int):
        return "an integer"
    return f"a {type(value).__name__}"


class Rule(abc.ABC):
    """What a value must be; :meth:`check` returns ``None`` or the problem."""

    def __init__(self, *, null: bool = False, doc: str = "") -> None:
        self.null, self.doc = null, doc

    def check(self, value: Any) -> str | None:
        """``None`` when ``value`` is valid, else what it must be."""
        if value is None:
            return None if self.null else f"must be {self.want()}, not null"
        return None if self.accepts(value) else self.problem(value)

    def problem(self, value: Any) -> str:
        """What is wrong with a (non-null) value that :meth:`accepts` refuses."""
        return f"must be {self.want()}"

    @abc.abstractmethod
    def describe(self) -> str:
        """What a valid value is, e.g. ``"an integer >= 1"``."""

    @abc.abstractmethod
    def accepts(self, value: Any) -> bool:
        """Whether a (non-null) value is valid."""

    def want(self) -> str:
        return self.describe() + (" or null" if self.null else "")

    def message(self, key: str, value: Any, problem: str) -> str:
        return f"{key}={_show(value)}: {problem}" + (f" ({self.doc})" if self.doc else "")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class Float(Rule):
    """A finite number in ``[lo, hi]`` (``lo_open`` / ``hi_open``: strict bounds); values of the
    types in ``also`` are accepted as they are."""

    kind = "a finite number"

    def __init__(self, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False, also: tuple[type, ...] = (), null: bool = False,
                 doc: str = "") -> None:
        super().__init__(null=null, doc=doc)
        self.lo, self.hi, self.lo_open, self.hi_open, self.also = lo, hi, lo_open, hi_open, also

    def describe(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self._bound(self.lo)}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self._bound(self.hi)}")
        return " ".join([self.kind, " and ".join(parts)]).strip()

    @staticmethod
    def _bound(bound: float) -> str:
        """An integer bound in full (``4294967295``, not ``4.29497e+09``), a float as ``:g``."""
        return str(bound) if isinstance(bound, int) else f"{bound:g}"

    def _typed(self, value: Any) -> bool:
        return _is_number(value) and math.isfinite(value)

    def problem(self, value: Any) -> str:
        if not self._typed(value):  # a string, a bool, nan / inf, a float for an integer
            return f"must be {self.want()}, not {_kind(value)}"
        return f"must be {self.want()}"

    def accepts(self, value: Any) -> bool:
        if self.also and isinstance(value, self.also):
            return True
        if not self._typed(value):
            return False
        lo, hi = self.lo, self.hi
        if lo is not None and (value < lo or (self.lo_open and value == lo)):
            return False
        return not (hi is not None and (value > hi or (self.hi_open and value == hi)))


class Int(Float):
    """An integer (not a bool, not 2.5) in ``[lo, hi]``."""

    kind = "an integer"

    def __init__(self, lo: int | None = None, hi: int | None = None, *, null: bool = False,
                 doc: str = "") -> None:
        super().__init__(lo, hi, null=null, doc=doc)

    def _typed(self, value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool)


class Bool(Rule):
    """``true`` or ``false``."""

    def describe(self) -> str:
        return "true or false"

    def accepts(self, value: Any) -> bool:
        return isinstance(value, bool)

    def problem(self, value: Any) -> str:
        return f"must be {self.want()}, not {_kind(value)}"


class Str(Rule):
    """A string (e.g. a path)."""

    def describe(self) -> str:
        return "a string"

    def accepts(self, value: Any) -> bool:
        return isinstance(value, str)

    def problem(self, value: Any) -> str:
        return f"must be {self.want()}, not {_kind(value)}"


class Choice(Rule):
    """One of ``options`` (same type: ``1`` is not ``true``).

    A value of another type than string options (a number, ``nan``, a section) is told it must
    be a string, not that it is none of the options.
    """

    def __init__(self, *options: Any, null: bool = False, doc: str = "") -> None:
        super().__init__(null=null, doc=doc)
        self.options = tuple(options)

    def describe(self) -> str:
        return "one of " + ", ".join(map(str, self.options))

    def accepts(self, value: Any) -> bool:
        return any(value == o and type(value) is type(o) for o in self.options)

    def problem(self, value: Any) -> str:
        if all(isinstance(o, str) for o in self.options) and not isinstance(value, str):
            names = " | ".join(self.options)
            return f"must be a string ({names}){' or null' if self.null else ''}, " \
                   f"not {_kind(value)}"
        return f"must be {self.want()}"


class ListOf(Rule):
    """A list whose items all satisfy ``item`` (``min_len`` to ``max_len`` of them)."""

    def __init__(self, item: Rule, *, min_len: int = 0, max_len: int | None = None,
                 null: bool = False, doc: str = "") -> None:
        super().__init__(null=null, doc=doc)
        self.item, self.min_len, self.max_len = item, min_len, max_len

    def describe(self) -> str:
        if self.max_len is not None and self.max_len == self.min_len:
            n = f"{self.min_len} "
        elif self.max_len is not None:
            n = f"{self.min_len} to {self.max_len} "
        else:
            n = f"at least {self.min_len} " if self.min_len else ""
        return f"a list of {n}items that are each {self.item.want()}"

    def accepts(self, value: Any) -> bool:
        return (isinstance(value, (list, tuple)) and len(value) >= self.min_len
                and (self.max_len is None or len(value) <= self.max_len))

    def check(self, value: Any) -> str | None:
        bad = super().check(value)
        if bad or value is None:
            return bad
        for i, v in enumerate(value):
            item_bad = self.item.check(v)
            if item_bad:
                return f"item {i} ({_show(v)}) {item_bad}"
        return None


class Kwargs:
    """A section of keyword arguments for ``target`` (default: the section's ``_target_``).

    Keys must be parameters of the target (unless it takes ``**kwargs`` and is not one of
    ``closed``); ``rules`` check the values of some of them. A rule may be a :class:`Kwargs`
    itself: a sub-section of keyword arguments (e.g. ``env.real.motion``, MotionOptions' fields),
    which may also be null when ``null`` is set on it.

    Keyword Args:
        target: the class or function (or its dotted path) the section builds.
        closed: targets whose ``**kwargs`` only catch keywords they refuse (RealUR5Env's
            renamed options): their keys must be named parameters all the same.
        hints: unknown key -> what to write instead (e.g. where a renamed option went).
        null: as a rule inside another :class:`Kwargs`: the sub-section may be null.
    """

    def __init__(self, rules: Mapping[str, Rule | Kwargs] | None = None, *,
                 target: Callable[..., Any] | str | None = None,
                 closed: Sequence[Callable[..., Any]] = (),
                 hints: Mapping[str, str] | None = None, null: bool = False) -> None:
        self.rules, self.target = dict(rules or {}), target
        self.closed, self.hints, self.null = tuple(closed), dict(hints or {}), null


Kinds = Mapping[str, Callable[..., Rule]]


def rules_of(schema: type, *, kinds: Kinds | None = None) -> dict[str, Rule | Kwargs]:
    """Dotted key -> rule of every field of the schema dataclass ``schema``.

    A field's type gives the rule (``int``: :class:`Int`, ``float``: :class:`Float`, ``bool``,
    ``str``, ``list[...]``: :class:`ListOf`, ``X | None``: null allowed) and its ``metadata``
    the rest (:mod:`csar_torchrl.schema`: ``range``, ``choices``, ``items``, ``length``,
    ``also``, ``doc``; ``kind`` names a rule of ``kinds``). A field typed with another schema
    dataclass is a sub-section: its keys are joined with a dot (``consensus.order``), or, with a
    ``target`` in its metadata, it is one :class:`Kwargs` section. A field of another type (a
    callable, ``Any``) has no rule.

    Examples:
        >>> from dataclasses import dataclass
        >>> from csar_torchrl.schema import option
        >>> @dataclass
        ... class Demo:
        ...     every: int = option(1, range=(1, 100), doc="period")
        ...     order: str | None = option("cta", choices=("cta", "atc"))
        >>> rules = rules_of(Demo)
        >>> rules["every"].describe(), rules["order"].want()
        ('an integer >= 1 and <= 100', 'one of cta, atc or null')
    """
    hints = typing.get_type_hints(schema)
    out: dict[str, Rule | Kwargs] = {}
    for f in dataclasses.fields(schema):
        hint, null = _optional(hints[f.name])
        meta = f.metadata
        if dataclasses.is_dataclass(hint) and "target" not in meta:
            out.update({f"{f.name}.{k}": r for k, r in rules_of(hint, kinds=kinds).items()})
            continue
        rule = _rule_of(hint, meta, null=null, kinds=kinds or {})
        if rule is not None:
            out[f.name] = rule
    return out


def _optional(hint: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, else ``(hint, False)``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) < len(typing.get_args(hint)):
            return (args[0] if len(args) == 1 else hint), True
    return hint, False


def _rule_of(hint: Any, meta: Mapping[str, Any], *, null: bool,
             kinds: Kinds) -> Rule | Kwargs | None:
    doc = meta.get("doc", "")
    if dataclasses.is_dataclass(hint):  # a section of keyword arguments
        target = meta["target"]
        return Kwargs(rules_of(hint, kinds=kinds), null=null,
                      target=hint if target == "self" else None if target == "_target_"
                      else target)
    if "kind" in meta:
        return kinds[meta["kind"]](null=null, doc=doc)
    if "choices" in meta:
        return Choice(*meta["choices"], null=null, doc=doc)
    if typing.get_origin(hint) in (list, tuple, Sequence):
        item, _ = _optional(typing.get_args(hint)[0])
        lo, hi = meta.get("length", (0, None))
        item_rule = _rule_of(item, meta.get("items", {}), null=False, kinds=kinds)
        return ListOf(item_rule, min_len=lo, max_len=hi, null=null, doc=doc)
    lo, hi = meta.get("range", (None, None))
    if hint is bool:
        return Bool(null=null, doc=doc)
    if hint is int:
        return Int(lo, hi, null=null, doc=doc)
    if hint is float:
        return Float(lo, hi, lo_open=meta.get("lo_open", False), hi_open=meta.get("hi_open", False),
                     also=meta.get("also", ()), null=null, doc=doc)
    if hint is str:
        return Str(null=null, doc=doc)
    return None


def _plain(cfg: Any) -> Any:
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def _resolve_target(target: Callable[..., Any] | str) -> Callable[..., Any]:
    if callable(target):
        return target
    from hydra.utils import get_object

    return get_object(target)


def _parameters(target: Callable[..., Any]) -> tuple[set[str], bool]:
    """Keyword parameters of ``target`` (a class: its ``__init__``) and whether it takes **kw."""
    fn = target.__init__ if inspect.isclass(target) else target
    params = inspect.signature(fn).parameters.values()
    names = {p.name for p in params
             if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"}
    return names, any(p.kind == p.VAR_KEYWORD for p in params)


def _suggest(key: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]}?" if close else ""


def _check_kwargs(prefix: str, section: Any, spec: Kwargs, errors: list[str]) -> None:
    target = spec.target or (section.get("_target_") if isinstance(section, Mapping) else None)
    try:
        resolved = _resolve_target(target) if target is not None else None
        names, var_kw = _parameters(resolved) if resolved is not None else (set(), True)
    except (ImportError, AttributeError, ValueError, TypeError) as err:
        errors.append(f"{prefix}._target_={_show(target)}: cannot be imported ({err})")
        return
    name = getattr(resolved, "__name__", target)
    if not isinstance(section, Mapping):
        takes = f" ({name}: {', '.join(sorted(names))})" if names else ""
        errors.append(f"{prefix}={_show(section)}: must be a section of keyword "
                      f"arguments{takes}, not {_kind(section)}")
        return
    if resolved is not None and (not var_kw or resolved in spec.closed):
        for key in section:
            if key not in names and key not in _HYDRA_KEYS:
                hint = f"; {spec.hints[key]}" if key in spec.hints else _suggest(key, names)
                errors.append(f"{prefix}.{key}: unknown key ({name} takes "
                              f"{', '.join(sorted(names))}){hint}")
    for key, rule in spec.rules.items():
        if key not in section:
            continue
        if isinstance(rule, Kwargs):
            if section[key] is not None or not rule.null:
                _check_kwargs(f"{prefix}.{key}", section[key], rule, errors)
            continue
        bad = rule.check(section[key])
        if bad:
            errors.append(rule.message(f"{prefix}.{key}", section[key], bad))


def _walk(prefix: str, node: Any, schema: Mapping[str, Any], errors: list[str],
          renamed: Mapping[str, str]) -> None:
    for key, value in node.items():
        path = f"{prefix}{key}"
        spec = schema.get(path)
        if isinstance(spec, Kwargs):
            _check_kwargs(path, value, spec, errors)
        elif isinstance(spec, Rule):
            bad = spec.check(value)
            if bad:
                errors.append(spec.message(path, value, bad))
        elif any(k.startswith(path + ".") for k in schema):
            if isinstance(value, Mapping):
                _walk(path + ".", value, schema, errors, renamed)
            else:
                subkeys = [k[len(path) + 1:] for k in schema if k.startswith(path + ".")]
                errors.append(f"{path}={_show(value)}: must be a section (with keys "
                              f"{', '.join(subkeys)})")
        else:
            siblings = [k[len(prefix):].split(".")[0] for k in schema if k.startswith(prefix)]
            hint = f"; {renamed[path]}" if path in renamed else _suggest(key, set(siblings))
            errors.append(f"{path}: unknown key{hint}")


def validate_config(
    cfg: Mapping[str, Any] | DictConfig,
    schema: Mapping[str, Any],
    *,
    checks: Sequence[Callable[[Mapping[str, Any]], str | None]] = (),
    renamed: Mapping[str, str] | None = None,
) -> None:
    """Raises :class:`ConfigError` listing every unknown key and bad value of ``cfg``.

    Args:
        cfg: the recipe config (interpolations are resolved first).
        schema: dotted key -> rule or :class:`Kwargs`.

    Keyword Args:
        checks: extra checks across keys; each returns an error message or ``None``.
        renamed: dotted key -> what to write instead, for keys that were renamed (the error of
            such a key names the new one).
    """
    try:
        plain = _plain(cfg)
    except Exception as err:  # an interpolation that does not resolve
        raise ConfigError(f"invalid config: cannot resolve it ({err})") from err
    errors: list[str] = []
    _walk("", plain, schema, errors, renamed or {})
    if not errors:
        errors = [m for m in (c(plain) for c in checks) if m]
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


