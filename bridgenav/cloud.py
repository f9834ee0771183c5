"""Point-cloud files: read and write PCD, PLY and NPY as (N, 3) float32 points.

The format is chosen by the file's suffix (case-insensitive):

========  ==========================================  ========================
suffix    encodings                                   library
========  ==========================================  ========================
``.pcd``  ``ascii``, ``binary`` (default),            pypcd4 (header, writing)
          ``binary_compressed``
``.ply``  ``ascii``, ``binary_little_endian``         plyfile
          (default; alias ``binary``),
          ``binary_big_endian``
``.npy``  ``binary`` (a plain ``(N, 3)`` array)       numpy
========  ==========================================  ========================

Reading keeps every point the file holds, NaN included: an organized PCD (``WIDTH`` x
``HEIGHT``) is returned flattened row by row, so invalid pixels stay NaN and
:func:`bridgenav.preprocess.preprocess` drops and counts them. Only the ``x``, ``y`` and ``z``
fields are read; other fields (``rgb``, ``intensity``, ``normal_x``, padding ``_``) are skipped.

What pypcd4 1.5.1 gets wrong, measured with hand-written files (``tests/test_cloud.py``), and
what this module does about it:

- a ``DATA binary`` or ``DATA ascii`` body shorter than ``POINTS`` by whole points is
  returned silently short; a ``binary_compressed`` body with a wrong size or corrupt LZF fails
  with ``TypeError``/``struct.error``; a header with an unknown line is misparsed (it stops
  after ten lines);
- ``DATA ascii`` is split on single spaces, so tabs, double or trailing spaces fail;
- ``binary_compressed`` fields with ``COUNT`` > 1 are laid out element-major, where PCL writes
  them point-major inside the field's block, and ``_`` padding fields are expected in the
  compressed data, where PCL leaves them out;
- writing ``binary_compressed`` silently falls back to ``DATA binary`` when LZF does not
  shrink the data (noisy float clouds often do not), and ``ascii`` is written with ten fixed
  decimals, which loses float32 digits below 0.1.

So pypcd4 validates the header fields (types, sizes, counts, ``DATA``), composes headers and
writes ``binary``; the bodies are decoded here, with PCL's layout and size checks, and
``ascii`` (9 significant digits, exact for float32) and ``binary_compressed`` (always
compressed, as PCL does) are written here. plyfile handles every
PLY case tried; its errors are wrapped. Every failure is a
:class:`~bridgenav.errors.CloudFormatError` naming the file and the problem; a file that cannot
be opened is an :class:`~bridgenav.errors.InvalidInputError`.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Final

import lzf
import numpy as np
from numpy.typing import ArrayLike, NDArray
from plyfile import PlyData, PlyElement, PlyParseError
from pypcd4 import Encoding, MetaData, PointCloud

from bridgenav.errors import CloudFormatError, InvalidInputError

__all__ = ["ENCODINGS", "read", "write"]

ENCODINGS: Final[Mapping[str, tuple[str, ...]]] = MappingProxyType(
    {
        ".pcd": ("binary", "ascii", "binary_compressed"),
        ".ply": ("binary_little_endian", "ascii", "binary_big_endian", "binary"),
        ".npy": ("binary",),
    }
)
"""Valid ``encoding`` values per suffix; the first one is the default."""

_PCD_KEYS: Final = frozenset(
    ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
)
_MAX_HEADER_LINES: Final = 256
_PCD_NUMPY: Final = {
    ("F", 4): "<f4", ("F", 8): "<f8",
    ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
    ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
}  # fmt: skip
_XYZ: Final = ("x", "y", "z")


def read(path: str | os.PathLike[str]) -> NDArray[np.float32]:
    """Read the points of a PCD, PLY or NPY file.

    Parameters
    ----------
    path
        A ``.pcd``, ``.ply`` or ``.npy`` file; the suffix picks the reader.

    Returns
    -------
    (N, 3) float32 array
        x, y, z in the file's frame and units (metres by convention). Non-finite points are
        kept; an organized PCD is flattened row by row. N may be 0 for a file that declares
        no points.

    Raises
    ------
    InvalidInputError
        The suffix is not one of ``.pcd``, ``.ply``, ``.npy``, or the file cannot be opened.
    CloudFormatError
        The file is truncated or corrupt, is not of the format its suffix claims, or has no
        x, y, z.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     write(Path(tmp) / "c.pcd", [[1.0, 2.0, 3.0]], encoding="binary_compressed")
    ...     read(Path(tmp) / "c.pcd").tolist()
    [[1.0, 2.0, 3.0]]
    """
    p = Path(path)
    suffix = _suffix(p)
    try:
        if suffix == ".ply":
            return _read_ply(p)  # from the path: plyfile is fast only on a memory map
        raw = p.read_bytes()
    except OSError as err:
        raise InvalidInputError(f"cannot read {p}: {err.strerror or err}") from err
    if suffix == ".pcd":
        return _read_pcd(raw, p)
    return _read_npy(raw, p)


def write(
    path: str | os.PathLike[str], points: ArrayLike, *, encoding: str | None = None
) -> None:
    """Write (N, 3) points to a PCD, PLY or NPY file as float32 x, y, z.

    Parameters
    ----------
    path
        Destination; the suffix (``.pcd``, ``.ply``, ``.npy``) picks the format. An existing
        file is replaced.
    points
        (N, 3) real numbers (metres); cast to float32. NaN and Inf are written as they are.
    encoding
        One of :data:`ENCODINGS` for the suffix; ``None`` takes the first (``binary`` for
        PCD, ``binary_little_endian`` for PLY).

    Raises
    ------
    InvalidInputError
        Unknown suffix or encoding, points not (N, 3) real numbers, or the file cannot be
        written.
    """
    p = Path(path)
    suffix = _suffix(p)
    valid = ENCODINGS[suffix]
    enc = valid[0] if encoding is None else encoding
    if enc not in valid:
        raise InvalidInputError(
            f"encoding {encoding!r} is not valid for {suffix} files; expected one of {valid}"
        )
    xyz = _as_xyz(points)
    try:
        if suffix == ".pcd":
            _write_pcd(p, xyz, enc)
        elif suffix == ".ply":
            _write_ply(p, xyz, enc)
        else:
            with p.open("wb") as fp:
                np.save(fp, xyz, allow_pickle=False)
    except OSError as err:
        raise InvalidInputError(f"cannot write {p}: {err.strerror or err}") from err


# ---------------------------------------------------------------------------------------- checks


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in ENCODINGS:
        raise InvalidInputError(
            f"{path}: unknown point-cloud suffix {path.suffix!r}; expected one of "
            f"{sorted(ENCODINGS)}"
        )
    return suffix


def _as_xyz(points: ArrayLike) -> NDArray[np.float32]:
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as err:
        raise InvalidInputError(f"points must be an (N, 3) array of numbers: {err}") from err
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (N, 3), got {arr.shape}")
    if arr.dtype.kind not in "fiub":
        raise InvalidInputError(f"points must be real numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float32)


# ------------------------------------------------------------------------------------------- PCD


def _split_pcd_header(raw: bytes, path: Path) -> tuple[list[str], int]:
    """The header lines up to and including ``DATA`` (comments dropped) and the body offset."""
    lines: list[str] = []
    pos = 0
    for _ in range(_MAX_HEADER_LINES):
        if pos >= len(raw):
            break
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        chunk, pos = raw[pos:end], end + 1
        try:
            line = chunk.decode("ascii").strip()
        except UnicodeDecodeError as err:
            where = f"line {len(lines) + 1} of the header" if lines else "the first line"
            raise CloudFormatError(
                f"{path}: {where} is not text; not a PCD file, or its header is damaged"
            ) from err
        if not line or line.startswith("#"):
            continue
        key = line.split(None, 1)[0].upper()
        if not lines and key not in _PCD_KEYS:
            raise CloudFormatError(
                f"{path}: not a PCD file (first header line {line[:40]!r} is not a PCD keyword)"
            )
        lines.append(line)
        if key == "DATA":
            return lines, pos
    raise CloudFormatError(
        f"{path}: the PCD header ends before its DATA line (file truncated, or not a PCD file)"
    )


def _parse_pcd_header(lines: list[str], path: Path) -> tuple[MetaData, list[str]]:
    """Validate the header with pypcd4, then the consistency pypcd4 does not check."""
    try:
        meta = MetaData.parse_header(lines)
    except (ValueError, TypeError) as err:  # pydantic.ValidationError is a ValueError
        detail = _pydantic_summary(err)
        raise CloudFormatError(f"{path}: invalid PCD header: {detail}") from err
    fields_line = next(ln for ln in lines if ln.split(None, 1)[0].upper() == "FIELDS")
    names = fields_line.split()[1:]  # pypcd4 renames "_" padding fields; keep the originals
    lengths = {"FIELDS": len(names), "SIZE": len(meta.size), "TYPE": len(meta.type)}
    lengths["COUNT"] = len(meta.count)
    if len(set(lengths.values())) != 1:
        raise CloudFormatError(f"{path}: PCD header lists {lengths} entries; they must agree")
    for name, t, s in zip(names, meta.type, meta.size, strict=True):
        if (t, s) not in _PCD_NUMPY:
            raise CloudFormatError(f"{path}: field {name!r} has unsupported TYPE {t} SIZE {s}")
    if meta.width * meta.height != meta.points:
        raise CloudFormatError(
            f"{path}: WIDTH {meta.width} x HEIGHT {meta.height} != POINTS {meta.points}"
        )
    for axis in _XYZ:
        hits = [i for i, n in enumerate(names) if n == axis]
        if len(hits) != 1:
            problem = "has no" if not hits else "repeats the"
            raise CloudFormatError(f"{path}: PCD {problem} field {axis!r} (fields: {names})")
        if meta.count[hits[0]] != 1:
            raise CloudFormatError(f"{path}: field {axis!r} has COUNT {meta.count[hits[0]]}")
    return meta, names


def _pydantic_summary(err: Exception) -> str:
    errors = getattr(err, "errors", None)
    if not callable(errors):
        return str(err)
    parts = [f"{'.'.join(map(str, e['loc'])) or 'header'}: {e['msg']}" for e in errors()[:4]]
    return "; ".join(parts)


def _read_pcd(raw: bytes, path: Path) -> NDArray[np.float32]:
    lines, start = _split_pcd_header(raw, path)
    meta, names = _parse_pcd_header(lines, path)
    body = memoryview(raw)[start:]
    n = meta.points
    if n == 0:
        return np.empty((0, 3), dtype=np.float32)
    fmts = [_PCD_NUMPY[(t, s)] for t, s in zip(meta.type, meta.size, strict=True)]
    widths = [s * c for s, c in zip(meta.size, meta.count, strict=True)]
    col = {name: i for i, name in enumerate(names)}
    out = np.empty((n, 3), dtype=np.float32)

    if meta.data == Encoding.ASCII:
        # PCL tokenises each line on runs of spaces, tabs and CRs; padding fields keep their
        # tokens in ASCII, so a field's column is the sum of the counts before it.
        first = np.cumsum([0, *meta.count])
        usecols = [int(first[col[a]]) for a in _XYZ]
        try:
            vals = np.loadtxt(
                io.StringIO(bytes(body).decode("ascii")),
                dtype=np.float64, usecols=usecols, ndmin=2, comments=None,
            )  # fmt: skip
        except (ValueError, UnicodeDecodeError) as err:
            raise CloudFormatError(f"{path}: DATA ascii does not parse: {err}") from err
        if len(vals) != n:
            raise CloudFormatError(
                f"{path}: DATA ascii holds {len(vals)} points; the header declares {n}"
                + (" (file truncated?)" if len(vals) < n else "")
            )
        out[:] = vals
        return out

    if meta.data == Encoding.BINARY:
        step = sum(widths)
        need = n * step
        if len(body) < need:  # PCL may leave padding after the data: more is fine
            raise CloudFormatError(
                f"{path}: DATA binary holds {len(body)} bytes; the header declares {n} points "
                f"x {step} bytes = {need} (file truncated?)"
            )
        offsets = np.cumsum([0, *widths])
        first = int(offsets[col["x"]])
        packed = [int(offsets[col[a]]) for a in _XYZ] == [first, first + 4, first + 8]
        if packed and all(fmts[col[a]] == "<f4" for a in _XYZ) and first % 4 == step % 4 == 0:
            # The common layout (float32 x, y, z side by side): one strided copy.
            rows = np.frombuffer(body, dtype="<f4", count=n * step // 4).reshape(n, -1)
            return np.array(rows[:, first // 4 : first // 4 + 3], dtype=np.float32)
        dtype = np.dtype(
            {
                "names": list(_XYZ),
                "formats": [fmts[col[a]] for a in _XYZ],
                "offsets": [int(offsets[col[a]]) for a in _XYZ],
                "itemsize": step,
            }
        )
        rec = np.frombuffer(body, dtype=dtype, count=n)
        for j, a in enumerate(_XYZ):
            out[:, j] = rec[a]
        return out

    # binary_compressed, as PCL writes it: uint32 compressed size, uint32 uncompressed size,
    # then LZF of the fields one block after another (padding "_" fields left out), each block
    # holding every point's COUNT values in turn.
    if len(body) < 8:
        raise CloudFormatError(f"{path}: DATA binary_compressed is cut before its size words")
    compressed, uncompressed = struct.unpack_from("<II", body)
    kept = [i for i, name in enumerate(names) if name != "_"]
    expected = n * sum(widths[i] for i in kept)
    if uncompressed != expected:
        raise CloudFormatError(
            f"{path}: DATA binary_compressed declares {uncompressed} uncompressed bytes; the "
            f"header's fields need {expected}"
        )
    if len(body) < 8 + compressed:
        raise CloudFormatError(
            f"{path}: DATA binary_compressed holds {len(body) - 8} compressed bytes; its size "
            f"word says {compressed} (file truncated?)"
        )
    try:
        buf = lzf.decompress(bytes(body[8 : 8 + compressed]), uncompressed)
    except ValueError as err:
        raise CloudFormatError(f"{path}: DATA binary_compressed is corrupt: {err}") from err
    if buf is None or len(buf) != uncompressed:
        got = f"more than {uncompressed}" if buf is None else f"{len(buf)}, not {uncompressed},"
        raise CloudFormatError(
            f"{path}: DATA binary_compressed decompresses to {got} bytes (corrupt data)"
        )
    block = {}
    off = 0
    for i in kept:
        block[names[i]] = off
        off += n * widths[i]
    for j, a in enumerate(_XYZ):
        out[:, j] = np.frombuffer(buf, dtype=fmts[col[a]], count=n, offset=block[a])
    return out


def _write_pcd(path: Path, xyz: NDArray[np.float32], encoding: str) -> None:
    cloud = PointCloud.from_xyz_points(xyz)
    if encoding == "binary" or len(xyz) == 0:
        cloud.save(path, encoding=Encoding(encoding))  # pypcd4 writes a bare header for 0
        return
    header = cloud.metadata.compose_header(data=Encoding(encoding)).encode("ascii")
    with path.open("wb") as fp:
        fp.write(header)
        if encoding == "ascii":
            np.savetxt(fp, xyz, fmt="%.9g")  # 9 significant digits: float32 exactly
            return
        columns = np.ascontiguousarray(xyz.T, dtype="<f4").tobytes()  # x, y, z blocks
        # Worst-case LZF expansion is one control byte per 32 literals; PCL allows 1.5x.
        packed = lzf.compress(columns, len(columns) + len(columns) // 16 + 64)
        fp.write(struct.pack("<II", len(packed), len(columns)))
        fp.write(packed)


# ------------------------------------------------------------------------------------------- PLY


def _read_ply(path: Path) -> NDArray[np.float32]:
    try:
        ply = PlyData.read(str(path))  # binary bodies memory-mapped; others parsed row by row
    except (PlyParseError, ValueError, struct.error) as err:
        raise CloudFormatError(f"{path}: not a valid PLY file: {err}") from err
    if "vertex" not in ply:
        have = [e.name for e in ply.elements]
        raise CloudFormatError(f"{path}: PLY has no 'vertex' element (elements: {have})")
    vertex = ply["vertex"]
    props = [p.name for p in vertex.properties]
    missing = [a for a in _XYZ if a not in props]
    if missing:
        raise CloudFormatError(f"{path}: PLY vertex has no {missing} (properties: {props})")
    out = np.empty((vertex.count, 3), dtype=np.float32)
    try:
        for j, a in enumerate(_XYZ):
            out[:, j] = vertex[a]
    except (TypeError, ValueError) as err:  # e.g. x declared as a list property
        raise CloudFormatError(f"{path}: PLY vertex x, y, z are not scalars: {err}") from err
    return out


def _write_ply(path: Path, xyz: NDArray[np.float32], encoding: str) -> None:
    arr = np.empty(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    arr["x"], arr["y"], arr["z"] = xyz.T
    byte_order = ">" if encoding == "binary_big_endian" else "<"
    PlyData(
        [PlyElement.describe(arr, "vertex")], text=encoding == "ascii", byte_order=byte_order
    ).write(str(path))


# ------------------------------------------------------------------------------------------- NPY


def _read_npy(raw: bytes, path: Path) -> NDArray[np.float32]:
    try:
        arr = np.load(io.BytesIO(raw), allow_pickle=False)
    except (ValueError, EOFError, OSError) as err:
        raise CloudFormatError(f"{path}: not a valid .npy file: {err}") from err
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiub":
        raise CloudFormatError(
            f"{path}: .npy holds a {arr.dtype} array of shape {arr.shape}; expected (N, 3) "
            "real numbers"
        )
    return np.ascontiguousarray(arr, dtype=np.float32)
