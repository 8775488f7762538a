"""The JSON schemas of every logged message, generated from the message
dataclasses, and a fast validator compiled from the same schemas.

One place for the writer and the reader: the recorder registers
:func:`channel_schema` for each JSON channel, the replay tools validate every
decoded message with :func:`validator` before using it, and
``docs/log-format.md``'s field tables are generated from here
(``python -m teapluck.runtime.schemadoc --write docs/log-format.md``; a test
fails when they differ). Inputs come from :mod:`teapluck.vocab.events`,
commands from :mod:`teapluck.vocab.commands`, outputs from
:mod:`teapluck.vocab.messages`; adding a field to one of them changes its
schema, and the documentation check fails until the field is described.

The schemas are JSON Schema 2020-12. Integers are 64-bit (what MCAP
times and Rerun columns hold), numbers finite doubles. ``strict`` schemas
(those in the log) refuse properties the dataclass does not have; the
reader's validator is lenient about extra properties (a newer writer's
additions), never about the types and shapes of the fields it uses.
"""
from __future__ import annotations

import dataclasses
import json
import types
import typing
from functools import lru_cache
from typing import Any, Callable

from teapluck.vocab import messages as _msgs
from teapluck.vocab.commands import COMMAND_TYPES
from teapluck.vocab.errors import LogError
from teapluck.vocab.events import EVENT_TYPES, NONFINITE_TEXT, Event
from teapluck.vocab.topics import (
    DEFAULT_INPUT_TOPIC,
    IMAGE_TOPIC,
    INPUT_TOPICS,
    OUTPUT_TOPICS,
    SUMMARY_TOPIC,
)

DRAFT = "https://json-schema.org/draft/2020-12/schema"
INT64 = {"type": "integer", "minimum": -(1 << 63), "maximum": (1 << 63) - 1}
NUMBER = {"type": "number", "minimum": -1.7976931348623157e308, "maximum": 1.7976931348623157e308}


def _commands() -> list[type]:
    """The finger's commands, by name."""
    return [COMMAND_TYPES[k] for k in sorted(COMMAND_TYPES)]


def _type_schema(tp: Any, strict: bool) -> dict[str, Any]:
    """The schema of one annotated type."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return {}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return dict(INT64)
    if tp is float:
        return dict(NUMBER)
    if tp is str:
        return {"type": "string"}
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_type_schema(a, strict) if a is not type(None) else {"type": "null"} for a in args]}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _type_schema(args[0], strict)}
        if len(set(args)) == 1:
            return {"type": "array", "items": _type_schema(args[0], strict),
                    "minItems": len(args), "maxItems": len(args)}
        return {"type": "array", "prefixItems": [_type_schema(a, strict) for a in args],
                "items": False, "minItems": len(args)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _type_schema(args[1], strict)}
    if dataclasses.is_dataclass(tp):
        return {"title": f"teapluck.{tp.__name__}", **_object(tp, strict, all_required=False)}
    raise TypeError(f"no JSON schema for the type {tp!r}")


def log_name(f: dataclasses.Field[Any]) -> str:
    """A dataclass field's name in the log: its ``metadata["log"]`` where the
    code's name differs from the log contract's, else the field's name."""
    return str(f.metadata.get("log", f.name))


def _object(cls: type, strict: bool, all_required: bool, extra: dict[str, Any] | None = None,
            first: tuple[str, ...] = ()) -> dict[str, Any]:
    """A dataclass as an object schema. ``all_required``: every field is
    always written (events: ``event_from_dict`` needs them all); otherwise
    fields with a default may be absent."""
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = dict(extra or {})
    required = list(first) + [k for k in (extra or {}) if k not in first]
    for f in dataclasses.fields(cls):
        name = log_name(f)
        props[name] = _type_schema(hints[f.name], strict)
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        if (all_required or not has_default) and name not in required:
            required.append(name)
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required}
    if strict:
        out["additionalProperties"] = False
    return out


def _event(cls: type[Event], strict: bool) -> dict[str, Any]:
    body = _object(cls, strict, True, {"kind": {"const": cls.kind}, "seq": dict(INT64)}, ("kind", "seq"))
    for name in getattr(cls, "nonfinite", ()):  # a non-finite float is logged as received, spelt as text
        body["properties"][name] = {"anyOf": [body["properties"][name],
                                              *({"const": t} for t in NONFINITE_TEXT)]}
    return {"title": f"teapluck.{cls.__name__}", **body}


def _command(cls: type, strict: bool) -> dict[str, Any]:
    return {"title": f"teapluck.{cls.__name__}",
            **_object(cls, strict, True, {"name": {"const": cls.name}, "seq": dict(INT64),
                                          "t_ns": dict(INT64)}, ("name", "seq", "t_ns"))}


CHANNEL_TITLES = {
    INPUT_TOPICS["force"]: "teapluck.ForceSample",
    INPUT_TOPICS["motors"]: "teapluck.MotorStatus",
    INPUT_TOPICS["detections"]: "teapluck.Detections",
    DEFAULT_INPUT_TOPIC: "teapluck.InputEvent",
    OUTPUT_TOPICS["command"]: "teapluck.Command",
    **{OUTPUT_TOPICS[k]: f"teapluck.{c.__name__}" for k, c in _msgs.OUTPUT_MESSAGES.items()},
    SUMMARY_TOPIC: "teapluck.RunSummary",
}
"""Every JSON channel of a log and its schema's title (``/camera/image`` is
protobuf ``foxglove.CompressedImage``)."""
JSON_TOPICS = tuple(CHANNEL_TITLES)
CHANNEL_ENCODINGS = {**{t: "json" for t in JSON_TOPICS}, IMAGE_TOPIC: "protobuf"}
"""The ``message_encoding`` of every channel the recorder writes."""


@lru_cache(maxsize=None)
def _channel_schema(topic: str, strict: bool) -> str:
    own = {v: k for k, v in INPUT_TOPICS.items()}
    if topic in own:
        body = _event(EVENT_TYPES[own[topic]], strict)
    elif topic == DEFAULT_INPUT_TOPIC:
        body = {"title": CHANNEL_TITLES[topic],
                "oneOf": [_event(c, strict) for k, c in sorted(EVENT_TYPES.items()) if k not in INPUT_TOPICS]}
    elif topic == OUTPUT_TOPICS["command"]:
        body = {"title": CHANNEL_TITLES[topic], "oneOf": [_command(c, strict) for c in _commands()]}
    elif topic == SUMMARY_TOPIC:
        body = {"title": CHANNEL_TITLES[topic], **_object(_msgs.RunSummary, strict, False)}
    else:
        kind = {v: k for k, v in OUTPUT_TOPICS.items()}[topic]
        cls = _msgs.OUTPUT_MESSAGES[kind]
        body = {"title": CHANNEL_TITLES[topic], **_object(cls, strict, False)}
    return json.dumps({"$schema": DRAFT, **body})


def channel_schema(topic: str, strict: bool = True) -> dict[str, Any]:
    """The JSON schema of a JSON channel's messages (``KeyError`` for a topic
    that is not one)."""
    if topic not in CHANNEL_TITLES:
        raise KeyError(topic)
    return json.loads(_channel_schema(topic, strict))


def channel_schema_bytes(topic: str) -> bytes:
    """The strict schema as the recorder stores it in the log."""
    return _channel_schema(topic, True).encode()


# -- the fast validator ---------------------------------------------------------
class Invalid(LogError, ValueError):
    """A message that does not fit its channel's schema; the text names the field."""


Check = Callable[[Any, str], None]
_JSON_TYPES: dict[str, Callable[[Any], bool]] = {
    "integer": lambda v: type(v) is int,
    "number": lambda v: type(v) in (int, float),
    "string": lambda v: type(v) is str,
    "boolean": lambda v: type(v) is bool,
    "null": lambda v: v is None,
    "array": lambda v: type(v) is list,
    "object": lambda v: type(v) is dict,
}
_NAMES = {"integer": "an integer", "number": "a number", "string": "a string", "boolean": "true or false",
          "null": "null", "array": "a list", "object": "an object"}
_IGNORED = {"$schema", "title", "description"}


def _show(v: Any) -> str:
    try:
        text = json.dumps(v)
    except (TypeError, ValueError, RecursionError):
        text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _where(path: str) -> str:
    return f"field {path!r}" if path else "the message"


def compile_schema(schema: dict[str, Any] | bool) -> Check:
    """A validator for the subset of JSON Schema these schemas use; it
    agrees with ``jsonschema`` on them (a test checks), in a few
    microseconds per message. Raises :class:`Invalid` naming the field."""
    if schema is True:
        return lambda v, p: None
    if schema is False:
        def never(v: Any, p: str) -> None:
            raise Invalid(f"{_where(p)} is not allowed")
        return never
    unknown = set(schema) - _IGNORED - {"type", "const", "properties", "required", "additionalProperties",
                                        "items", "prefixItems", "minItems", "maxItems", "minimum", "maximum",
                                        "oneOf", "anyOf"}
    if unknown:
        raise TypeError(f"the fast validator does not know {sorted(unknown)}")
    if set(schema) - _IGNORED == {"type", "minimum", "maximum"} and schema["type"] in ("integer", "number"):
        return _scalar(schema["type"], schema["minimum"], schema["maximum"])  # the common case, in one step
    checks: list[Check] = []
    if "type" in schema:
        t = schema["type"]
        ok, name = _JSON_TYPES[t], _NAMES[t]

        def type_check(v: Any, p: str) -> None:
            if not ok(v):
                raise Invalid(f"{_where(p)} is {_show(v)}, not {name}")
        checks.append(type_check)
    if "const" in schema:
        c = schema["const"]

        def const_check(v: Any, p: str) -> None:
            if v != c or type(v) is not type(c):
                raise Invalid(f"{_where(p)} is {_show(v)}, not {_show(c)}")
        checks.append(const_check)
    if "minimum" in schema or "maximum" in schema:
        lo, hi = schema.get("minimum"), schema.get("maximum")

        def range_check(v: Any, p: str) -> None:
            if type(v) in (int, float) and not ((lo is None or v >= lo) and (hi is None or v <= hi)):
                raise Invalid(f"{_where(p)} is {_show(v)}, out of range")
        checks.append(range_check)
    if "properties" in schema or "required" in schema or "additionalProperties" in schema:
        props = {k: compile_schema(s) for k, s in schema.get("properties", {}).items()}
        required = tuple(schema.get("required", ()))
        extra = schema.get("additionalProperties", True)
        extra_check = None if extra is True else compile_schema(extra)

        def object_check(v: Any, p: str) -> None:
            if type(v) is not dict:
                return
            for k in required:
                if k not in v:
                    raise Invalid(f"{_where(_join(p, k))} missing")
            for k, x in v.items():
                c = props.get(k)
                if c is not None:
                    c(x, f"{p}.{k}" if p else k)
                elif extra_check is not None:
                    extra_check(x, f"{p}.{k}" if p else k)
        checks.append(object_check)
    if any(k in schema for k in ("items", "prefixItems", "minItems", "maxItems")):
        prefix = [compile_schema(s) for s in schema.get("prefixItems", ())]
        rest = compile_schema(schema.get("items", True))
        lo_n, hi_n = schema.get("minItems", 0), schema.get("maxItems")

        def array_check(v: Any, p: str) -> None:
            if type(v) is not list:
                return
            if len(v) < lo_n or (hi_n is not None and len(v) > hi_n):
                want = f"{lo_n}" if hi_n == lo_n else f"{lo_n}..{'' if hi_n is None else hi_n}"
                raise Invalid(f"{_where(p)} has {len(v)} items, not {want}")
            for i, x in enumerate(v):
                (prefix[i] if i < len(prefix) else rest)(x, f"{p}[{i}]")
        checks.append(array_check)
    if "anyOf" in schema:
        alts = [compile_schema(s) for s in schema["anyOf"]]

        def any_check(v: Any, p: str) -> None:
            errors = []
            for a in alts:
                try:
                    a(v, p)
                    return
                except Invalid as e:
                    errors.append(str(e))
            raise Invalid(" and ".join(dict.fromkeys(errors)))
        checks.append(any_check)
    if "oneOf" in schema:
        checks.append(_one_of(schema["oneOf"]))
    if len(checks) == 1:
        return checks[0]

    def all_checks(v: Any, p: str) -> None:
        for c in checks:
            c(v, p)
    return all_checks


def _scalar(kind: str, lo: float, hi: float) -> Check:
    """``{"type": "integer" | "number", "minimum": lo, "maximum": hi}``."""
    name = _NAMES[kind]
    types = (int,) if kind == "integer" else (int, float)

    def check(v: Any, p: str) -> None:
        if type(v) not in types:
            raise Invalid(f"{_where(p)} is {_show(v)}, not {name}")
        if not lo <= v <= hi:  # NaN too (never JSON, but Python's json reads it)
            raise Invalid(f"{_where(p)} is {_show(v)}, out of range")
    return check


def _one_of(alts: list[dict[str, Any]]) -> Check:
    """``oneOf`` over objects told apart by a constant property (``kind``,
    ``name``): the branch it names is the only one that can match."""
    keys = {next(iter(k for k, s in a.get("properties", {}).items() if "const" in s), None) for a in alts}
    if len(keys) != 1 or None in keys:
        raise TypeError("the fast validator's oneOf needs branches told apart by one constant property")
    key = keys.pop()
    branches = {a["properties"][key]["const"]: compile_schema(a) for a in alts}
    if len(branches) != len(alts):
        raise TypeError(f"oneOf branches share a {key!r}")
    known = ", ".join(map(str, branches))

    def check(v: Any, p: str) -> None:
        if type(v) is not dict:
            raise Invalid(f"{_where(p)} is {_show(v)}, not an object")
        if key not in v:
            raise Invalid(f"{_where(_join(p, key))} missing")
        tag = v[key]
        c = branches.get(tag) if isinstance(tag, str) else None
        if c is None:
            raise Invalid(f"{_where(_join(p, key))} is {_show(tag)}, not one of {known}")
        c(v, p)
    return check


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


@lru_cache(maxsize=None)
def validator(topic: str) -> Check | None:
    """The reader's (lenient) validator for ``topic``'s messages: call it as
    ``check(obj, "")``; ``None`` for a topic that is not a JSON channel of
    teapluck's."""
    if topic not in CHANNEL_TITLES:
        return None
    return compile_schema(channel_schema(topic, strict=False))


def validate(topic: str, obj: Any) -> None:
    """:class:`Invalid` (naming the field) if ``obj`` does not fit ``topic``'s schema."""
    check = validator(topic)
    if check is not None:
        check(obj, "")
