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
validation.

Decoding refuses before it allocates. The meta part is at most :data:`MAX_META_BYTES` and
the body :data:`MAX_BODY_BYTES`; both are parsed by pydantic's JSON parser (never Python's
``json``, which accepts ``Infinity`` and recurses without bound), whose nesting limit (about
200 levels) is below Python's recursion limit. Every number in the meta part is a strict
integer in [0, 2**63 - 1]; an array has 1 to :data:`MAX_NDIM` dimensions, exactly the dtype
its field declares (a uint8 buffer is never widened to float64) and no dimension larger than
the kind's element cap (``max_array_elements`` of the model), which also bounds the
elements of all the frame's arrays together. Every buffer must be referenced by the body
exactly once. The models themselves bound the integers (int64) and floats (finite) of the
body. The buffers are not checksummed: the transport (TCP, TLS) protects them, and a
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
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from bridgenav.errors import InvalidInputError
from bridgenav.msgs.arrays import ARRAY_DTYPES, DECODE_CONTEXT, DECODE_USED, ENCODE_CONTEXT
from bridgenav.msgs.models import (
    INT64_MAX,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    BaseMsg,
    ControlProgressMsg,
    ErrorEventMsg,
    LocalizationStatusMsg,
    MissionGoalMsg,
    MissionStatusMsg,
    PathMsg,
    PointCloudMsg,
    RobotPoseMsg,
    RouteMsg,
    SteelMapMsg,
    StructureMsg,
    TrajectoryMsg,
    VelocityCommandMsg,
)

__all__ = [
    "INT64_MAX", "KINDS", "MAGIC", "MAX_ARRAYS", "MAX_BODY_BYTES", "MAX_META_BYTES", "MAX_NDIM",
    "MESSAGE_ADAPTER", "CodecError", "Message", "decode", "encode", "peek_kind",
]

MAGIC = b"BNAV"
_LAYOUT = 1
_PREFIX = struct.Struct("<4sBBHIII")
_ALIGN = 8
#: The most arrays one frame may carry (a structure has one polygon per cluster).
MAX_ARRAYS = 4096
#: The most dimensions of an array on the wire.
MAX_NDIM = 4
#: The largest meta part: the array table of MAX_ARRAYS arrays fits with room to spare.
MAX_META_BYTES = 256 * 1024
#: The largest JSON body (a structure of a few thousand clusters and vertices is ~1 MB).
MAX_BODY_BYTES = 4 * 1024 * 1024


_Count = Annotated[int, Field(ge=0, le=INT64_MAX)]


class _Meta(BaseModel):
    """The meta part, strictly: strings where strings belong, integers in int64, no floats."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    kind: Annotated[str, Field(max_length=64)]
    schema_name: Annotated[str, Field(alias="schema", max_length=64)]
    version: _Count
    arrays: Annotated[
        list[tuple[Annotated[str, Field(max_length=8)],
                   Annotated[list[_Count], Field(min_length=1, max_length=MAX_NDIM)],
                   _Count, _Count]],
        Field(max_length=MAX_ARRAYS),
    ]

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
    | ErrorEventMsg
    | SteelMapMsg
    | LocalizationStatusMsg,
    Field(discriminator="kind"),
]
"""Any bridgenav message: a union discriminated by ``kind``."""

#: kind tag -> model class.
KINDS: dict[str, type[BaseMsg]] = {
    cls.model_fields["kind"].default: cls
    for cls in (
        PointCloudMsg, RobotPoseMsg, StructureMsg, RouteMsg, PathMsg, TrajectoryMsg,
        VelocityCommandMsg,
        MissionGoalMsg, MissionStatusMsg, ControlProgressMsg, ErrorEventMsg,
        SteelMapMsg, LocalizationStatusMsg,
    )
}
#: Validates any message (a dict or JSON) through the discriminated union; built once.
MESSAGE_ADAPTER: TypeAdapter[Any] = TypeAdapter(Message)

M = TypeVar("M", bound=BaseMsg)


class CodecError(InvalidInputError):
    """Bytes that do not decode to the expected message (wrong kind, unknown version,
    truncated, corrupt), or an object that cannot be encoded."""


def encode(msg: BaseMsg) -> bytes:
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
    if not isinstance(msg, BaseMsg) or KINDS.get(kind) is not type(msg):  # type: ignore[arg-type]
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
def decode(data: Any, expected: None = None) -> BaseMsg: ...
def decode(data: Any, expected: type[M] | None = None) -> BaseMsg:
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
    if meta_len > MAX_META_BYTES or body_len > MAX_BODY_BYTES:
        raise CodecError(f"oversized frame header: meta {meta_len} B (at most {MAX_META_BYTES}),"
                         f" body {body_len} B (at most {MAX_BODY_BYTES})")
    body_end = _PREFIX.size + meta_len + body_len
    if len(view) < body_end:
        raise CodecError(f"truncated frame: {len(view)} bytes, header needs {body_end}")
    meta_b = view[_PREFIX.size:_PREFIX.size + meta_len]
    body_b = view[_PREFIX.size + meta_len:body_end]
    if zlib.crc32(body_b, zlib.crc32(meta_b)) != crc:
        raise CodecError("corrupt frame: checksum of the JSON header does not match")
    meta = _read_meta(meta_b)
    if meta.schema_name != SCHEMA_NAME:
        raise CodecError(f"unknown schema {meta.schema_name!r} (expected {SCHEMA_NAME!r})")
    kind = meta.kind
    cls = KINDS.get(kind)
    if cls is None:
        raise CodecError(f"unknown message kind {kind!r}; known: {sorted(KINDS)}")
    if expected is not None and cls is not expected:
        want = expected.model_fields["kind"].default if expected in KINDS.values() else expected
        raise CodecError(f"wrong message kind: expected {want!r}, got {kind!r}")
    if meta.version != SCHEMA_VERSION:
        raise CodecError(
            f"unknown schema version {meta.version!r} of {kind!r} "
            f"(this build reads {SCHEMA_VERSION})"
        )
    buffers = _read_arrays(view, _aligned(body_end), meta.arrays, cls)
    used: set[int] = set()
    context = {DECODE_CONTEXT: buffers, DECODE_USED: used}
    try:
        if expected is None:
            msg = MESSAGE_ADAPTER.validate_json(bytes(body_b), context=context)
        else:
            msg = cls.model_validate_json(bytes(body_b), context=context)
    except ValidationError as err:
        raise CodecError(f"invalid {kind!r} message: {_summary(err)}") from err
    if len(used) != len(buffers):
        raise CodecError(f"corrupt frame: {len(buffers) - len(used)} of {len(buffers)} array "
                         "buffers are referenced by no field")
    return msg


def peek_kind(data: Any) -> str:
    """The ``kind`` of a frame without validating it (for routing and logging)."""
    view = _as_view(data)
    try:
        _, _, _, _, meta_len, _, _ = _PREFIX.unpack_from(view)
    except struct.error as err:
        raise CodecError(f"not a readable bridgenav frame ({err})") from err
    if meta_len > MAX_META_BYTES:
        raise CodecError(f"not a readable bridgenav frame (meta of {meta_len} B)")
    return _read_meta(view[_PREFIX.size:_PREFIX.size + meta_len]).kind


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


def _read_meta(meta_b: memoryview) -> _Meta:
    try:
        return _Meta.model_validate_json(bytes(meta_b))
    except ValidationError as err:
        raise CodecError(f"corrupt frame: unreadable meta ({_summary(err)})") from err


def _read_arrays(view: memoryview, start: int, descr: list[tuple[str, list[int], int, int]],
                 cls: type[BaseMsg]) -> list[np.ndarray]:
    cap = cls.max_array_elements
    table = []
    end = start
    total = 0
    for i, (dtype_s, dims, offset, nbytes) in enumerate(descr):
        dtype = ARRAY_DTYPES.get(dtype_s)
        if dtype is None:
            raise CodecError(f"corrupt frame: bad descriptor of array {i}: dtype {dtype_s!r} "
                             f"is not one of {sorted(ARRAY_DTYPES)}")
        shape = tuple(dims)
        if max(shape) > cap:  # before the product: a 0 beside 2**62 would hide it
            raise CodecError(f"oversized array {i}: shape {list(shape)} exceeds the "
                             f"{cap}-element cap of {cls.__name__}")
        count = math.prod(shape)
        total += count
        if total > cap:
            raise CodecError(f"oversized frame: {total} array elements, more than the "
                             f"{cap}-element cap of {cls.__name__}")
        if count * dtype.itemsize != nbytes:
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
