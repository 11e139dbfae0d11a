"""The payload codec: pydantic messages <-> msgpack bytes, numpy arrays as raw bytes.

Every payload is a msgpack map `{"schema": NAME, "v": VERSION, "body": {...}}`. Arrays travel
as `{"dtype": "<u1", "shape": [...], "data": <bytes>}` with no copy beyond msgpack's own.
Decoding checks the schema name and version, then validates the body with the message model:
a payload that fails any step raises WireError naming the schema and the field, so a service
can count it, log it and keep serving.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, TypeVar

import msgpack
import numpy as np
import numpy.typing as npt
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    PlainSerializer,
    ValidationError,
    WithJsonSchema,
)

from shared.errors import EvcatcherError

# Refuse arrays past this size on decode: a malformed or hostile payload must not make a
# service allocate gigabytes (a packed VGA BEHI is 38 KB; a batch of 12 inputs ~ 3 MB).
MAX_ARRAY_BYTES = 16 * 1024 * 1024
# Refuse whole payloads past this before unpacking them (the largest message is one array
# plus a few fields); every msgpack container and string is bounded by it as well.
MAX_PAYLOAD_BYTES = MAX_ARRAY_BYTES + 64 * 1024
# Strings quoted back in an error message (a schema name, a field path) are cut to this.
_QUOTE_CHARS = 60
_ALLOWED_DTYPES = frozenset({"|u1", "|i1", "<u2", "<i2", "<i4", "<i8", "<f2", "<f4", "<f8", "|b1"})


class WireError(EvcatcherError):
    """A payload could not be decoded into the expected message."""


def _array_from_wire(value: Any) -> npt.NDArray[Any]:
    if isinstance(value, np.ndarray):
        return value
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise ValueError("an array must be a map with dtype, shape and data")
    dtype_name, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype_name not in _ALLOWED_DTYPES:
        raise ValueError(f"array dtype {dtype_name!r} is not allowed")
    if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise ValueError("array shape must be a list of non-negative integers")
    if not isinstance(data, bytes):
        raise ValueError("array data must be bytes")
    dtype = np.dtype(dtype_name)
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if count * dtype.itemsize > MAX_ARRAY_BYTES:
        raise ValueError(f"array of {count * dtype.itemsize} bytes exceeds {MAX_ARRAY_BYTES}")
    if len(data) != count * dtype.itemsize:
        raise ValueError(
            f"array data holds {len(data)} bytes, shape {shape} needs {count * dtype.itemsize}"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _array_to_wire(array: npt.NDArray[Any]) -> dict[str, Any]:
    contiguous = np.ascontiguousarray(array)
    return {
        "dtype": contiguous.dtype.str,
        "shape": list(contiguous.shape),
        "data": contiguous.tobytes(),
    }


WireArray = Annotated[
    npt.NDArray[Any],
    BeforeValidator(_array_from_wire),
    PlainSerializer(_array_to_wire),
    WithJsonSchema({"type": "object", "description": "numpy array: dtype, shape, raw bytes"}),
]
"""A numpy array field of a message (raw bytes on the wire, read-only view on decode)."""


class Message(BaseModel):
    """Base of every message: strict fields, a schema name and version checked on decode."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, arbitrary_types_allowed=True, allow_inf_nan=False
    )
    schema_name: ClassVar[str] = "message"
    schema_version: ClassVar[int] = 1
    # Earlier versions of the schema that still decode: their bodies lack only fields that
    # have defaults (a new service reads an old recording or an old peer).
    older_versions: ClassVar[tuple[int, ...]] = ()

    @classmethod
    def reads_version(cls, version: object) -> bool:
        """Whether a payload of this schema version decodes (`True` and `1.0` are not 1)."""
        return type(version) is int and (
            version == cls.schema_version or version in cls.older_versions
        )


M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    """Serialise a message to msgpack bytes."""
    body = message.model_dump(mode="python")
    envelope = {"schema": message.schema_name, "v": message.schema_version, "body": body}
    packed: bytes = msgpack.packb(envelope, use_bin_type=True)
    return packed


def clamp(value: float, low: float, high: float) -> float:
    """A finite float into a message field's bounds, in floats (np.clip of one value costs
    about 4 us, this 0.3: it runs on every prediction)."""
    return min(max(float(value), low), high)


def _quote(value: Any) -> str:
    """repr() of a value from a payload, cut short: a hostile name must not flood the log."""
    text = repr(value)
    return text if len(text) <= _QUOTE_CHARS else text[: _QUOTE_CHARS - 3] + "..."


def decode(payload: bytes, kind: type[M]) -> M:
    """Parse msgpack bytes as message type `kind`; raise WireError naming what is wrong."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError(
            f"{kind.schema_name}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}"
        )
    try:
        envelope = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as error:  # msgpack raises several unrelated types on garbage
        raise WireError(
            f"{kind.schema_name}: payload is not msgpack ({_quote(str(error))})"
        ) from None
    if not isinstance(envelope, dict) or set(envelope) != {"schema", "v", "body"}:
        raise WireError(f"{kind.schema_name}: payload is not a message envelope")
    if envelope["schema"] != kind.schema_name:
        raise WireError(f"expected a {kind.schema_name} message, got {_quote(envelope['schema'])}")
    # `type(...) is int`: True == 1 and 1.0 == 1 are not version 1.
    if not kind.reads_version(envelope["v"]):
        raise WireError(
            f"{kind.schema_name}: schema version {_quote(envelope['v'])}, this service speaks {kind.schema_version}"
        )
    try:
        return kind.model_validate(envelope["body"])
    except ValidationError as error:
        first = error.errors(include_url=False, include_input=False)[0]
        where = _quote(".".join(str(part) for part in first["loc"]) or "body").strip("'\"")
        raise WireError(f"{kind.schema_name}: {where}: {first['msg']}") from None
    except RecursionError:  # a body nested deeper than the validator's stack
        raise WireError(f"{kind.schema_name}: body is nested too deeply") from None
