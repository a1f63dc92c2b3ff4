"""What every typed record of a JSON channel shares: its bytes and back (compact JSON, checked
fields raising :class:`Undecodable`), and the field readers the records decode with.

Each record is a frozen dataclass whose fields are those of its channel's JSON Schema
(``schemas/NAME.json``, the one description of the format: :meth:`schema` returns it, and
``tests/recording/test_messages.py`` checks every record's fields, required ones and types
against it). ``encode()`` gives exactly the bytes piflog has always written (same key order,
compact JSON; orjson straight from the arrays for the force series); ``decode(bytes)`` checks
what the reader relies on — a required field missing or of the wrong type raises
:class:`Undecodable`, the reader's damage kind ``schema`` — and ignores fields it does not know,
so recordings made before or after a field was added still read.

Free-form parts stay JSON objects (:data:`JsonObject`): the scene, markers and ``extra`` of the
session record, and the learner's own entries in a round record (cells, chosen trials,
verification: ``piflog.learn`` builds and reads them, the schema file describes them).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import orjson

from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.mcap.damage import SchemaDecodeFailed


class Undecodable(SchemaDecodeFailed):
    """A message whose payload does not decode (or lacks what its channel promises)."""


# --------------------------------------------------------------------------- JSON plumbing


def plain_json(value: Any) -> Any:
    """Plain JSON types from numpy values, tuples and dataclasses."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return plain_json(asdict(value))
    return value


def _dumps(payload: Mapping[str, Any]) -> bytes:
    """A JSON channel's message as piflog writes it: compact, numpy values as plain JSON."""
    return json.dumps(plain_json(dict(payload)), separators=(",", ":"), allow_nan=False).encode()


def _loads(data: bytes | str, what: str) -> JsonObject:
    # orjson: a third of json's time on the trial table's records; both refuse what piflog
    # never writes (NaN is refused by json.dumps(allow_nan=False) and orjson alike)
    try:
        obj = orjson.loads(data)
    except (orjson.JSONDecodeError, RecursionError) as exc:
        raise Undecodable(f"{what} message is not JSON ({exc})") from None
    if type(obj) is not dict:
        raise Undecodable(f"{what} message is not a JSON object")
    return cast(JsonObject, obj)


def _object(value: Any, what: str) -> JsonObject:
    if type(value) is not dict:
        raise Undecodable(f"{what} message is not a JSON object")
    return cast(JsonObject, value)


# Field readers: ``data[name]`` checked for its type; ``what`` names the channel in the message.
# A required field is read with ``data[name]`` given (missing: :func:`_require`); an optional
# one with ``data.get(name)``, None when absent.

_MISSING = object()


def _require(data: JsonObject, names: tuple[str, ...], what: str) -> None:
    for name in names:
        if name not in data:
            raise Undecodable(f"{what} message without {name}")


def _wrong(name: str, value: Any, expected: str, what: str) -> Undecodable:
    shown = repr(value)
    shown = shown if len(shown) <= 40 else shown[:37] + "..."
    return Undecodable(f"{what} message with {name} {shown} (expected {expected})")


def _int(data: JsonObject, name: str, what: str) -> int:
    value = data.get(name)
    if type(value) is not int:
        raise _wrong(name, value, "an integer", what)
    return value


def _opt_int(data: JsonObject, name: str, what: str) -> int | None:
    value = data.get(name)
    if value is not None and type(value) is not int:
        raise _wrong(name, value, "an integer or null", what)
    return value


def _number(data: JsonObject, name: str, what: str) -> float:
    value = data.get(name)
    if type(value) not in (int, float) or not math.isfinite(cast(float, value)):
        raise _wrong(name, value, "a number", what)
    return cast(float, value)


def _opt_number(data: JsonObject, name: str, what: str) -> float | None:
    value = data.get(name)
    if value is not None and (type(value) not in (int, float) or not math.isfinite(value)):
        raise _wrong(name, value, "a number or null", what)
    return cast("float | None", value)


def _str(data: JsonObject, name: str, what: str, default: Any = _MISSING) -> str:
    value = data.get(name, default)
    if type(value) is not str:
        raise _wrong(name, value, "a string", what)
    return value


def _bool(data: JsonObject, name: str, what: str, default: Any = _MISSING) -> bool:
    value = data.get(name, default)
    if type(value) is not bool:
        raise _wrong(name, value, "true or false", what)
    return value


def _opt_bool(data: JsonObject, name: str, what: str) -> bool | None:
    value = data.get(name)
    if value is not None and type(value) is not bool:
        raise _wrong(name, value, "true, false or null", what)
    return value


def _opt_object(data: JsonObject, name: str, what: str) -> JsonObject | None:
    value = data.get(name)
    if value is not None and type(value) is not dict:
        raise _wrong(name, value, "an object or null", what)
    return cast("JsonObject | None", value)


def _numbers(value: Any, name: str, what: str, length: int | None = None) -> tuple[float, ...]:
    if type(value) is not list or not all(
        type(v) in (int, float) and math.isfinite(v) for v in value
    ):
        raise _wrong(name, value, "a list of numbers", what)
    if length is not None and len(value) != length:
        raise _wrong(name, value, f"{length} numbers", what)
    return tuple(value)


def _opt_numbers(
    data: JsonObject, name: str, what: str, length: int | None = None
) -> tuple[float, ...] | None:
    value = data.get(name)
    return None if value is None else _numbers(value, name, what, length)


def _objects(value: Any, name: str, what: str) -> tuple[JsonObject, ...]:
    if type(value) is not list or not all(type(v) is dict for v in value):
        raise _wrong(name, value, "a list of objects", what)
    return tuple(value)


def _series(value: Any, name: str, what: str, kinds: str = "if", ndim: int = 1) -> np.ndarray:
    """A numeric series as an array: float64 (``kinds`` "if") or int64 (``kinds`` "i")."""
    if type(value) is not list:
        raise _wrong(name, value, "a list of numbers", what)
    try:
        array = np.asarray(value)
    except ValueError:  # ragged
        raise _wrong(name, value, "a list of numbers", what) from None
    if array.size and (array.dtype.kind not in kinds or array.ndim != ndim):
        raise _wrong(name, value, "a list of numbers", what)
    if array.size == 0:
        array = array.reshape((0,) * ndim)
    return array.astype(np.int64 if kinds == "i" else np.float64, copy=False)


def _same_length(arrays: Sequence[np.ndarray | None], what: str) -> None:
    lengths = {len(a) for a in arrays if a is not None}
    if len(lengths) > 1:
        raise Undecodable(f"{what} message with series of different lengths")


R = TypeVar("R", bound="_Record")


class _Record:
    """What every record has: its channel, the bytes, their decoding, its JSON Schema."""

    CHANNEL: ClassVar[Channel]

    def to_json(self) -> JsonObject:
        """The message as a JSON object, keys in the order written."""
        raise NotImplementedError

    def encode(self) -> bytes:
        """The message's bytes, exactly as piflog writes them."""
        return _dumps(self.to_json())

    @classmethod
    def from_json(cls: type[R], data: JsonObject) -> R:
        """The record from a decoded JSON object; raises :class:`Undecodable`."""
        raise NotImplementedError

    @classmethod
    def decode(cls: type[R], data: bytes | str) -> R:
        """The record from a message's bytes; raises :class:`Undecodable` when they are not
        JSON, or a required field is missing or of the wrong type."""
        return cls.from_json(_loads(data, cls.CHANNEL.topic))

    @classmethod
    def schema(cls) -> JsonObject:
        """The channel's JSON Schema (``schemas/NAME.json``)."""
        return ch.json_schema(cls.CHANNEL.schema)
