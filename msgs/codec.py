"""The codec: one binary frame per message, raw array buffers beside a small JSON body.

Frame layout (all integers little-endian)::

    offset  size  field
    0       4     magic b"BNAV"
    4       1     frame layout version (1)
    5       1     flags (0; reserved, e.g. for compression)
    6       2     reserved (0)
    8       4     meta_len   - bytes of the meta JSON
    12      4     body_len   - bytes of the body JSON
    16      4     crc32 of meta + body
    20      ...   meta JSON  {"kind", "schema", "version", "arrays": [[dtype, shape, off, nbytes]]}
    ...     ...   body JSON  the model's fields; each array replaced by {"$array": i}
    ...     0-7   zero padding to a multiple of 8
    ...     ...   array buffers, C order, little-endian, each at an 8-aligned offset

The meta part is read first, so a wrong kind or an unknown version is reported before any
validation. The buffers are not checksummed: the transport (TCP, TLS) protects them, and a
CRC over a 3.6 MB cloud costs more than the whole codec (see ``bench/transport.py``).

Decoding is zero-copy for arrays: they are read-only views into the bytes given to
:func:`decode`. Every failure raises :class:`CodecError`.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Annotated, Any, TypeVar, overload

import numpy as np
from pydantic import Field, TypeAdapter, ValidationError

from bridgenav.errors import InvalidInputError
from bridgenav.msgs.arrays import ARRAY_DTYPES, DECODE_CONTEXT, ENCODE_CONTEXT
from bridgenav.msgs.models import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    ControlProgressMsg,
    ErrorEventMsg,
    MissionGoalMsg,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    RobotPoseMsg,
    RouteMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
    _Message,
)

__all__ = [
    "KINDS", "MAGIC", "MESSAGE_ADAPTER", "CodecError", "Message", "decode", "encode", "peek_kind",
]

MAGIC = b"BNAV"
_LAYOUT = 1
_PREFIX = struct.Struct("<4sBBHIII")
_ALIGN = 8
_MAX_ARRAYS = 4096

Message = Annotated[
    PointCloudMsg
    | RobotPoseMsg
    | StructureMsg
    | RouteMsg
    | PathMsg
    | TrajectoryMsg
    | VelocityCommandMsg
    | MissionGoalMsg
    | MissionStatusMsg
    | ControlProgressMsg
    | ErrorEventMsg,
    Field(discriminator="kind"),
]
"""Any bridgenav message: a union discriminated by ``kind``."""

#: kind tag -> model class.
KINDS: dict[str, type[_Message]] = {
    cls.model_fields["kind"].default: cls
    for cls in (
        PointCloudMsg, RobotPoseMsg, StructureMsg, RouteMsg, PathMsg, TrajectoryMsg,
        VelocityCommandMsg,
        MissionGoalMsg, MissionStatusMsg, ControlProgressMsg, ErrorEventMsg,
    )
}
#: Validates any message (a dict or JSON) through the discriminated union; built once.
MESSAGE_ADAPTER: TypeAdapter[Any] = TypeAdapter(Message)

M = TypeVar("M", bound=_Message)


class CodecError(InvalidInputError):
    """Bytes that do not decode to the expected message (wrong kind, unknown version,
    truncated, corrupt), or an object that cannot be encoded."""


def encode(msg: _Message) -> bytes:
    """Encode a message into one frame (see the module docstring).

    Parameters
    ----------
    msg : any model of :data:`Message`.

    Returns
    -------
    bytes : the frame; its size is the arrays' bytes plus a few hundred bytes.

    Raises
    ------
    CodecError : ``msg`` is not a bridgenav message.

    Examples
    --------
    >>> from bridgenav.msgs.models import Header, RobotPoseMsg
    >>> pose = RobotPoseMsg(header=Header(stamp_ns=1, frame_id="map"), x_m=1.0, y_m=2.0,
    ...                     yaw_rad=0.5)
    >>> decode(encode(pose), RobotPoseMsg) == pose
    True
    """
    kind = getattr(msg, "kind", None)
    if not isinstance(msg, _Message) or KINDS.get(kind) is not type(msg):  # type: ignore[arg-type]
        raise CodecError(f"cannot encode an object of type {type(msg).__name__}")
    arrays: list[np.ndarray] = []
    body = msg.__pydantic_serializer__.to_json(
        msg, context={ENCODE_CONTEXT: arrays}, round_trip=True
    )
    descr = []
    offset = 0
    for a in arrays:
        offset = _aligned(offset)
        descr.append([a.dtype.str, list(a.shape), offset, a.nbytes])
        offset += a.nbytes
    meta = json.dumps(
        {"kind": kind, "schema": SCHEMA_NAME, "version": msg.header.schema_version,
         "arrays": descr},
        separators=(",", ":"),
    ).encode()
    head = _PREFIX.pack(
        MAGIC, _LAYOUT, 0, 0, len(meta), len(body), zlib.crc32(body, zlib.crc32(meta))
    )
    start = _PREFIX.size + len(meta) + len(body)
    parts: list[Any] = [head, meta, body, bytes(_aligned(start) - start)]
    pos = 0
    for a, (_, _, off, _) in zip(arrays, descr, strict=True):
        if off > pos:
            parts.append(bytes(off - pos))
        parts.append(memoryview(a).cast("B") if a.size else b"")
        pos = off + a.nbytes
    return b"".join(parts)


@overload
def decode(data: Any, expected: type[M]) -> M: ...
@overload
def decode(data: Any, expected: None = None) -> _Message: ...
def decode(data: Any, expected: type[M] | None = None) -> _Message:
    """Decode one frame.

    Parameters
    ----------
    data : bytes-like (bytes, bytearray, memoryview) or anything with ``__bytes__`` such as
        a ``zenoh.ZBytes`` payload. Arrays in the result are read-only views into it.
    expected : the model class wanted; None accepts any kind.

    Returns
    -------
    The message, an instance of ``expected`` when given.

    Raises
    ------
    CodecError : not a bridgenav frame, truncated or corrupt, an unknown kind or schema
        version, a kind other than ``expected``, or fields that fail validation.
    """
    view = _as_view(data)
    if bytes(view[:len(MAGIC)]) != MAGIC[:len(view)] or not view:
        raise CodecError(f"not a bridgenav frame (starts {bytes(view[:8])!r}, "
                         f"expected {MAGIC!r})")
    if len(view) < _PREFIX.size:
        raise CodecError(
            f"truncated frame: {len(view)} bytes, shorter than the {_PREFIX.size}-byte prefix"
        )
    _, layout, flags, _, meta_len, body_len, crc = _PREFIX.unpack_from(view)
    if layout != _LAYOUT:
        raise CodecError(f"unknown frame layout {layout} (this build reads {_LAYOUT})")
    if flags != 0:
        raise CodecError(f"unsupported frame flags 0x{flags:02x}")
    body_end = _PREFIX.size + meta_len + body_len
    if len(view) < body_end:
        raise CodecError(f"truncated frame: {len(view)} bytes, header needs {body_end}")
    meta_b = view[_PREFIX.size:_PREFIX.size + meta_len]
    body_b = view[_PREFIX.size + meta_len:body_end]
    if zlib.crc32(body_b, zlib.crc32(meta_b)) != crc:
        raise CodecError("corrupt frame: checksum of the JSON header does not match")
    try:
        meta = json.loads(bytes(meta_b))
        kind, schema, version, descr = (meta["kind"], meta["schema"], meta["version"],
                                        meta["arrays"])
    except (ValueError, KeyError, TypeError) as err:
        raise CodecError(f"corrupt frame: unreadable meta ({err})") from err
    if schema != SCHEMA_NAME:
        raise CodecError(f"unknown schema {schema!r} (expected {SCHEMA_NAME!r})")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise CodecError(f"unknown message kind {kind!r}; known: {sorted(KINDS)}")
    if expected is not None and cls is not expected:
        want = expected.model_fields["kind"].default if expected in KINDS.values() else expected
        raise CodecError(f"wrong message kind: expected {want!r}, got {kind!r}")
    if version != SCHEMA_VERSION:
        raise CodecError(
            f"unknown schema version {version!r} of {kind!r} (this build reads {SCHEMA_VERSION})"
        )
    buffers = _read_arrays(view, _aligned(body_end), descr)
    context = {DECODE_CONTEXT: buffers}
    try:
        if expected is None:
            return MESSAGE_ADAPTER.validate_json(bytes(body_b), context=context)
        return cls.model_validate_json(bytes(body_b), context=context)
    except ValidationError as err:
        raise CodecError(f"invalid {kind!r} message: {_summary(err)}") from err


def peek_kind(data: Any) -> str:
    """The ``kind`` of a frame without validating it (for routing and logging)."""
    view = _as_view(data)
    try:
        _, _, _, _, meta_len, _, _ = _PREFIX.unpack_from(view)
        return str(json.loads(bytes(view[_PREFIX.size:_PREFIX.size + meta_len]))["kind"])
    except (struct.error, ValueError, KeyError, TypeError) as err:
        raise CodecError(f"not a readable bridgenav frame ({err})") from err


# -- helpers --------------------------------------------------------------------------------


def _aligned(n: int) -> int:
    return (n + _ALIGN - 1) // _ALIGN * _ALIGN


def _as_view(data: Any) -> memoryview:
    if isinstance(data, bytes | bytearray | memoryview):
        view = memoryview(data)
    elif hasattr(data, "__bytes__") and not isinstance(data, str):
        view = memoryview(bytes(data))  # zenoh.ZBytes: one copy out of the zenoh buffer
    else:
        raise CodecError(f"cannot decode an object of type {type(data).__name__}; expected bytes")
    if view.ndim != 1 or view.itemsize != 1:
        view = view.cast("B")
    return view


def _read_arrays(view: memoryview, start: int, descr: Any) -> list[np.ndarray]:
    if not isinstance(descr, list) or len(descr) > _MAX_ARRAYS:
        raise CodecError("corrupt frame: bad array table")
    table = []
    end = start
    for i, d in enumerate(descr):
        try:
            dtype_s, shape, offset, nbytes = d
            dtype = ARRAY_DTYPES[dtype_s]
            shape = tuple(int(n) for n in shape)
            offset, nbytes = int(offset), int(nbytes)
        except (KeyError, TypeError, ValueError) as err:
            raise CodecError(f"corrupt frame: bad descriptor of array {i}: {d!r}") from err
        count = math.prod(shape)
        if not shape or min(shape) < 0 or offset < 0 or count * dtype.itemsize != nbytes:
            raise CodecError(
                f"corrupt frame: array {i} is {dtype_s} {list(shape)} but claims {nbytes} bytes"
            )
        table.append((dtype, shape, count, start + offset))
        end = max(end, start + offset + nbytes)
    if len(view) < end:
        raise CodecError(f"truncated frame: {len(view)} bytes, the arrays need {end}")
    if len(view) > end:
        raise CodecError(f"corrupt frame: {len(view) - end} trailing bytes")
    out = []
    for dtype, shape, count, lo in table:
        if count == 0:
            a = np.empty(shape, dtype=dtype)
            a.flags.writeable = False
        else:
            a = np.frombuffer(view, dtype=dtype, count=count, offset=lo).reshape(shape)
        out.append(a)
    return out


def _summary(err: ValidationError) -> str:
    parts = []
    for e in err.errors(include_url=False)[:3]:
        loc = ".".join(str(x) for x in e["loc"]) or "(message)"
        parts.append(f"{loc}: {e['msg']}")
    more = err.error_count() - len(parts)
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")
