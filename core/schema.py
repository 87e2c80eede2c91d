"""Strict validation of plain documents (a parsed TOML or JSON file) through pydantic v2.

The settings and records stay plain frozen dataclasses (cheap to import, typed for mypy, their
own domain checks in ``__post_init__``); this module derives a strict pydantic model from each
dataclass's annotations and validates a document against it before the dataclass is built:

* a bool is not a number, a string is not a list, a table is not a list, nor a list a table;
* numbers are finite (``inf`` and ``nan`` are refused);
* every key must be a field (a typo is never ignored; a record read back may declare itself
  open, ``__schema_open__ = True``, when only some of its keys are checked here), and a nested
  dataclass is a nested table;
* ``tuple[...]`` fields take a list (what TOML and JSON give) of the right length.

Two field metadata keys shape the document: ``{"document": False}`` leaves a field out of it
(where the settings were read from, never a key of the file), ``{"document_type": T}`` names the
file's type when it differs from the value's (an axis name or index; ``__post_init__``
converts). A dataclass's ``__post_init__`` error names its own table; it is placed under the
path being read (``sim`` + ``n_agents`` -> ``sim.n_agents``).

Errors are one :class:`~core.errors.ConfigError` naming the field path
(``devices.imu.stream_hz: must be one of 5, 10, ...``). pydantic is imported only here, and this
module only when a document is read (``core.config.from_table``), so the start-up of commands
that read no document does not pay for it.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import types
import typing
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, TypeAdapter, ValidationError
from pydantic import create_model as _create_model
from pydantic_core import PydanticCustomError

from core.document import check_depth
from core.errors import ConfigError

_CONFIG = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
# A record whose other keys are its readers' (``__schema_open__ = True`` on the dataclass):
# the fields named are checked, the rest is let through.
_OPEN = ConfigDict(strict=True, extra="ignore", allow_inf_nan=False)
_UNSET: Any = None  # the model's default for an optional field; never passed to the dataclass


def describe(value: Any) -> str:
    """A short description of a wrong value for an error message."""
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list | tuple):
        return f"a list of {len(value)}"
    if isinstance(value, datetime.date | datetime.time):
        return f"a date/time ({value})"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _union_check(members: tuple[Any, ...]) -> Any:
    adapters = [
        TypeAdapter(m)
        if isinstance(m, type) and issubclass(m, BaseModel)
        else TypeAdapter(m, config=_CONFIG)
        for m in members
    ]
    names = " or ".join(_type_word(m) for m in members)

    def check(value: Any) -> Any:
        for adapter in adapters:
            try:
                return adapter.validate_python(value)
            except ValidationError:
                continue
        raise PydanticCustomError(
            "union_type",
            "must be {names}, got {got}",
            {
                "names": names,
                "got": describe(value),
            },
        )

    return BeforeValidator(check)


def _type_word(tp: Any) -> str:
    if tp is type(None):
        return "absent"
    if get_origin(tp) is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    origin = get_origin(tp)
    if origin is Annotated:
        return _type_word(get_args(tp)[0])
    if origin is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
        return "a table"
    if origin in (list, tuple):
        return "a list"
    return {int: "an integer", float: "a number", str: "text", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _translate(tp: Any) -> Any:
    """The strict pydantic type for a dataclass field's annotation."""
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _model(tp)
    origin, args = get_origin(tp), get_args(tp)
    if origin is Annotated:
        return Annotated[(_translate(args[0]), *tp.__metadata__)]
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner: Any = tuple[_translate(args[0]), ...]  # type: ignore[misc]
        else:
            inner = tuple[tuple(_translate(a) for a in args)]  # type: ignore[misc]
        return Annotated[inner, BeforeValidator(_as_tuple)]
    if origin is list:
        return list[_translate(args[0])]  # type: ignore[misc]
    if origin is dict:
        return dict[_translate(args[0]), _translate(args[1])]  # type: ignore[misc]
    if origin in (Union, types.UnionType):
        members = tuple(_translate(a) for a in args)
        others = [m for m in members if m is not type(None)]
        if len(others) == 1:  # X | None: pydantic's nullable X, whose errors keep their path
            return others[0] | None
        return Annotated[Any, _union_check(members)]
    return tp


@functools.cache
def _model(cls: type) -> type[BaseModel]:
    hints = get_type_hints(cls, include_extras=True)
    fields: dict[str, Any] = {}
    names: dict[str, str] = {}  # model field -> dataclass field
    for f in dataclasses.fields(cls):
        if not f.init or f.metadata.get("document", True) is False:
            continue
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        # A field whose file form differs from its value (an axis name for an axis index)
        # names the file's type in its metadata; its ``__post_init__`` converts.
        annotation = _translate(f.metadata.get("document_type", hints[f.name]))
        # A field named like a BaseModel attribute (``schema``) is held under another name.
        name = f"{f.name}_" if hasattr(BaseModel, f.name) else f.name
        if name != f.name:
            annotation = Annotated[annotation, Field(alias=f.name)]
        names[name] = f.name
        fields[name] = (annotation, ... if required else _UNSET)
    config = _OPEN if getattr(cls, "__schema_open__", False) else _CONFIG
    model = _create_model(f"{cls.__name__}Schema", __config__=config, **fields)
    model.__dataclass__ = cls
    model.__dataclass_names__ = names
    return model


def _within(path: str, field: str) -> str:
    """``field`` (named by a dataclass's own check, which knows only its own table) placed under
    ``path``: ``sim`` + ``n_agents`` -> ``sim.n_agents``; ``devices.transmitter.channels`` +
    ``transmitter.channels.mode`` -> ``devices.transmitter.channels.mode``."""
    if not path or field == path or field.startswith((f"{path}.", f"{path}[")):
        return field
    parts = path.split(".")
    for i in range(1, len(parts)):
        tail = ".".join(parts[i:])
        if field == tail or field.startswith((f"{tail}.", f"{tail}[")):
            return ".".join(parts[:i]) + "." + field
    return f"{path}.{field}"


def _build(value: Any, path: str) -> Any:
    """The dataclasses (with their ``__post_init__`` checks) from a validated model."""
    if isinstance(value, BaseModel):
        cls = type(value).__dataclass__  # type: ignore[attr-defined]
        names = type(value).__dataclass_names__  # type: ignore[attr-defined]
        kwargs = {
            names[name]: _build(getattr(value, name), field_path(path, [names[name]]))
            for name in value.model_fields_set
        }
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            field = _within(path, exc.field)
            if field == exc.field:
                raise
            raise ConfigError(field, str(exc).split(": ", 1)[-1]) from None
    if isinstance(value, tuple | list):
        return type(value)(_build(v, field_path(path, [i])) for i, v in enumerate(value))
    if isinstance(value, dict):
        return {k: _build(v, field_path(path, [str(k)])) for k, v in value.items()}
    return value


_MESSAGES = {
    "missing": "missing required setting",
    "extra_forbidden": "unknown setting",
    "int_type": "must be an integer, got {got}",
    "float_type": "must be a number, got {got}",
    "finite_number": "must be a finite number, got {got}",
    "bool_type": "must be true or false, got {got}",
    "string_type": "must be text, got {got}",
    "tuple_type": "must be a list, got {got}",
    "list_type": "must be a list, got {got}",
    "model_type": "must be a table of settings, got {got}",
    "dict_type": "must be a table, got {got}",
}


def _message(err: Any) -> str:
    kind, got, ctx = err["type"], describe(err.get("input")), err.get("ctx") or {}
    if kind in _MESSAGES:
        return _MESSAGES[kind].format(got=got)
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected', '')}, got {got}"
    if kind in ("too_short", "too_long"):
        return f"must have {ctx.get('min_length', ctx.get('max_length'))} entries, got {got}"
    if kind == "union_type":
        return str(err["msg"])
    bounds = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}
    bounds |= {"less_than_equal": "<="}
    if kind in bounds:
        limit = next(iter(ctx.values()), "")
        return f"must be {bounds[kind]} {limit}, got {got}"
    return f"{str(err['msg'])[:1].lower()}{str(err['msg'])[1:]}, got {got}"


def field_path(prefix: str, loc: typing.Sequence[int | str]) -> str:
    path = prefix
    for part in loc:
        if isinstance(part, int):
            path += f"[{part}]"
        else:
            path = f"{path}.{part}" if path else str(part)
    return path


def _checked(cls: type, data: Any, prefix: str) -> BaseModel:
    check_depth(data, prefix or "<document>")
    model = _model(cls)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = list(err["loc"])
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            # a fixed-length list that is too short: name the list, not its missing entry
            loc, message = loc[:-1], f"has too few entries, got {describe(err.get('input'))}"
        else:
            message = _message(err)
        raise ConfigError(field_path(prefix, loc) or "<document>", message) from None


def validate(cls: type, data: Any, prefix: str = "") -> Any:
    """Build the dataclass ``cls`` from the plain document ``data`` in strict mode; a wrong
    document is a :class:`ConfigError` whose field is ``prefix`` plus the path in ``data``."""
    return _build(_checked(cls, data, prefix), prefix)


def validate_changes(cls: type, data: Any, prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` that ``data`` sets, checked as :func:`validate` checks them."""
    checked = _checked(cls, data, prefix)
    names = type(checked).__dataclass_names__  # type: ignore[attr-defined]
    return {
        names[n]: _build(getattr(checked, n), field_path(prefix, [names[n]]))
        for n in checked.model_fields_set
    }
