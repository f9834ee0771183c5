"""Tests of bridgenav.cloud: round trips, files written byte by byte, and every bad file."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from bridgenav import cloud
from bridgenav.errors import CloudFormatError, InvalidInputError

XYZ = np.array([[1.0, 2.0, 3.0], [-4.5, 5.25, 6.0], [7.0, -8.0, 0.125]], dtype=np.float32)


# ------------------------------------------------------------------------------------ helpers


def pcd_header(
    fields: str,
    sizes: str,
    types: str,
    counts: str,
    width: int,
    data: str,
    *,
    height: int = 1,
    points: int | None = None,
    comment: bool = True,
) -> bytes:
    """A PCD v0.7 header as PCL writes it (the FIELDS ... DATA lines, one per key)."""
    lines = ["# .PCD v0.7 - Point Cloud Data file format"] if comment else []
    lines += [
        "VERSION 0.7",
        f"FIELDS {fields}",
        f"SIZE {sizes}",
        f"TYPE {types}",
        f"COUNT {counts}",
        f"WIDTH {width}",
        f"HEIGHT {height}",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {width * height if points is None else points}",
        f"DATA {data}",
    ]
    return ("\n".join(lines) + "\n").encode("ascii")


def lzf_literals(data: bytes) -> bytes:
    """LZF made of literal runs only: a control byte c < 32, then c + 1 literal bytes."""
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i : i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def compressed_body(blocks: bytes, *, lzf: bytes | None = None) -> bytes:
    """uint32 compressed size, uint32 uncompressed size (little-endian), then the LZF data."""
    packed = lzf_literals(blocks) if lzf is None else lzf
    return struct.pack("<II", len(packed), len(blocks)) + packed


def columns(*arrays: np.ndarray) -> bytes:
    """Field blocks one after another, as binary_compressed lays them out."""
    return b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)


def put(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def rgb_float(r: int, g: int, b: int) -> np.float32:
    return np.array([(r << 16) | (g << 8) | b], dtype="<u4").view("<f4")[0]


# ------------------------------------------------------------------------------- round trips


class TestRoundTrip:
    @pytest.mark.parametrize(
        ("suffix", "encoding"),
        [(s, e) for s, encodings in cloud.ENCODINGS.items() for e in (None, *encodings)],
    )
    def test_every_format_and_encoding_is_exact(self, tmp_path, suffix, encoding):
        rng = np.random.default_rng(3)
        pts = (rng.normal(size=(2000, 3)) * [3.0, 0.01, 1e-4]).astype(np.float32)
        pts[17] = np.nan  # organized clouds keep invalid pixels as NaN
        pts[18, 2] = np.inf
        path = tmp_path / f"c{suffix}"
        cloud.write(path, pts, encoding=encoding)
        back = cloud.read(path)
        assert back.dtype == np.float32 and back.shape == pts.shape
        np.testing.assert_array_equal(back, pts)

    @pytest.mark.parametrize(
        ("suffix", "encoding", "marker"),
        [
            (".pcd", "ascii", b"DATA ascii\n"),
            (".pcd", "binary", b"DATA binary\n"),
            (".pcd", "binary_compressed", b"DATA binary_compressed\n"),
            (".ply", "ascii", b"format ascii 1.0"),
            (".ply", "binary", b"format binary_little_endian 1.0"),
            (".ply", "binary_big_endian", b"format binary_big_endian 1.0"),
        ],
    )
    def test_the_file_uses_the_requested_encoding(self, tmp_path, suffix, encoding, marker):
        # Random floats do not compress: pypcd4 would silently write DATA binary instead.
        pts = np.random.default_rng(0).random((5000, 3)).astype(np.float32)
        path = tmp_path / f"c{suffix}"
        cloud.write(path, pts, encoding=encoding)
        assert marker in path.read_bytes()[:400]

    def test_compressed_is_smaller_for_a_regular_cloud(self, tmp_path):
        grid = np.stack(np.meshgrid(np.arange(100), np.arange(100), [0.0]), -1).reshape(-1, 3)
        pts = (grid * 0.01).astype(np.float32)
        cloud.write(tmp_path / "b.pcd", pts, encoding="binary")
        cloud.write(tmp_path / "c.pcd", pts, encoding="binary_compressed")
        assert (tmp_path / "c.pcd").stat().st_size < 0.8 * (tmp_path / "b.pcd").stat().st_size
        np.testing.assert_array_equal(cloud.read(tmp_path / "c.pcd"), pts)

    @pytest.mark.parametrize("name", ["e.pcd", "e.ply", "e.npy"])
    @pytest.mark.parametrize("encoding_index", [0, 1])
    def test_empty_cloud(self, tmp_path, name, encoding_index):
        path = tmp_path / name
        encodings = cloud.ENCODINGS[path.suffix]
        encoding = encodings[min(encoding_index, len(encodings) - 1)]
        cloud.write(path, np.empty((0, 3)), encoding=encoding)
        assert cloud.read(path).shape == (0, 3)

    def test_float64_and_int_input_are_written_as_float32(self, tmp_path):
        cloud.write(tmp_path / "a.npy", np.array([[1, 2, 3]], dtype=np.int64))
        cloud.write(tmp_path / "b.pcd", np.array([[0.1, 0.2, 0.3]], dtype=np.float64))
        assert cloud.read(tmp_path / "a.npy").tolist() == [[1.0, 2.0, 3.0]]
        np.testing.assert_array_equal(
            cloud.read(tmp_path / "b.pcd"), np.array([[0.1, 0.2, 0.3]], dtype=np.float32)
        )

    def test_suffix_is_case_insensitive(self, tmp_path):
        cloud.write(tmp_path / "UP.PCD", XYZ)
        np.testing.assert_array_equal(cloud.read(tmp_path / "UP.PCD"), XYZ)


# ------------------------------------------------------------------- hand-written PCD files


class TestHandWrittenPCD:
    def test_binary_xyz(self, tmp_path):
        path = put(tmp_path, "a.pcd", pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary")
                   + XYZ.astype("<f4").tobytes())  # fmt: skip
        np.testing.assert_array_equal(cloud.read(path), XYZ)

    def test_binary_with_rgb_intensity_and_fields_before_x(self, tmp_path):
        dt = np.dtype([("intensity", "<f4"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                       ("rgb", "<f4"), ("ring", "<u2")])  # fmt: skip
        rec = np.zeros(3, dt)
        rec["intensity"] = [10, 20, 30]
        rec["x"], rec["y"], rec["z"] = XYZ.T
        rec["rgb"] = rgb_float(255, 0, 0)
        rec["ring"] = [1, 2, 3]
        head = pcd_header("intensity x y z rgb ring", "4 4 4 4 4 2", "F F F F F U",
                          "1 1 1 1 1 1", 3, "binary")  # fmt: skip
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + rec.tobytes())), XYZ)

    def test_binary_with_padding_count_4_and_double_field(self, tmp_path):
        # PCL's PointXYZRGBNormal-style layout: "_" padding with COUNT > 1 between fields.
        dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", (4,)),
                       ("normal", "<f4", (3,)), ("t", "<f8")])  # fmt: skip
        rec = np.zeros(3, dt)
        rec["x"], rec["y"], rec["z"] = XYZ.T
        rec["_"] = 0xAB
        rec["normal"] = [0.0, 0.0, 1.0]
        rec["t"] = 12.5
        head = pcd_header("x y z _ normal t", "4 4 4 1 4 8", "F F F U F F", "1 1 1 4 3 1", 3,
                          "binary")  # fmt: skip
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + rec.tobytes())), XYZ)

    def test_binary_fields_in_another_order(self, tmp_path):
        head = pcd_header("z x y", "4 4 4", "F F F", "1 1 1", 3, "binary")
        body = XYZ[:, [2, 0, 1]].astype("<f4").tobytes()
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + body)), XYZ)

    def test_binary_with_trailing_bytes(self, tmp_path):
        # PCL's writer stretches the file to a page before mapping it: extra bytes may follow.
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary")
        path = put(tmp_path, "a.pcd", head + XYZ.tobytes() + b"\0" * 4096)
        np.testing.assert_array_equal(cloud.read(path), XYZ)

    def test_binary_double_xyz(self, tmp_path):
        head = pcd_header("x y z", "8 8 8", "F F F", "1 1 1", 3, "binary")
        path = put(tmp_path, "a.pcd", head + XYZ.astype("<f8").tobytes())
        np.testing.assert_array_equal(cloud.read(path), XYZ)

    def test_organized_cloud_with_nan_points_is_flattened_row_by_row(self, tmp_path):
        w, h = 4, 3
        grid = np.zeros((h, w, 3), np.float32)
        grid[..., 0] = np.arange(w)[None, :]  # x = column
        grid[..., 1] = np.arange(h)[:, None]  # y = row
        grid[..., 2] = 1.5
        grid[1, 2] = np.nan  # an invalid depth pixel
        grid[2, 0] = np.nan
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", w, "binary", height=h)
        got = cloud.read(put(tmp_path, "o.pcd", head + grid.astype("<f4").tobytes()))
        assert got.shape == (w * h, 3)
        np.testing.assert_array_equal(got, grid.reshape(-1, 3))
        assert np.flatnonzero(np.isnan(got).any(axis=1)).tolist() == [1 * w + 2, 2 * w + 0]

    def test_ascii_with_nan_tabs_spaces_crlf_and_integer_rgb(self, tmp_path):
        head = pcd_header("x y z rgb", "4 4 4 4", "F F F U", "1 1 1 1", 4, "ascii")
        body = (b"1 2 3 4278190080\n"
                b"nan\tnan\tnan 0\r\n"
                b"  -4.5   5.25 6  255 \n"
                b"\n"
                b"7e0 -8 0.125 16711680\n")  # fmt: skip
        got = cloud.read(put(tmp_path, "a.pcd", head + body))
        want = np.array([[1, 2, 3], [np.nan] * 3, [-4.5, 5.25, 6], [7, -8, 0.125]], np.float32)
        np.testing.assert_array_equal(got, want)

    def test_ascii_padding_tokens_are_skipped(self, tmp_path):
        # In ASCII the "_" field keeps its tokens (PCL skips COUNT of them).
        head = pcd_header("_ x y z", "1 4 4 4", "U F F F", "2 1 1 1", 3, "ascii")
        body = b"".join(b"9 9 %g %g %g\n" % tuple(p) for p in XYZ)
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + body)), XYZ)

    def test_ascii_organized(self, tmp_path):
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 2, "ascii", height=2)
        body = b"0 0 1\nnan nan nan\n0 1 1\n1 1 1\n"
        got = cloud.read(put(tmp_path, "a.pcd", head + body))
        assert got.shape == (4, 3) and np.isnan(got[1]).all() and got[3].tolist() == [1, 1, 1]

    def test_binary_compressed_xyz(self, tmp_path):
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary_compressed")
        body = compressed_body(columns(XYZ[:, 0], XYZ[:, 1], XYZ[:, 2]))
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "c.pcd", head + body)), XYZ)

    def test_binary_compressed_with_a_back_reference(self, tmp_path):
        # x = [1, 1, 1]: 4 literal bytes, then a back-reference copying 8 bytes from 4 back
        # (control byte: length - 2 = 6 in the top 3 bits, distance - 1 = 3 in the next byte).
        one = np.float32(1.0).tobytes()
        x_block = one * 3
        lzf_x = bytes([3]) + one + bytes([6 << 5, 3])
        y_block, z_block = columns(XYZ[:, 1]), columns(XYZ[:, 2])
        packed = lzf_x + lzf_literals(y_block + z_block)
        blocks = x_block + y_block + z_block
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary_compressed")
        got = cloud.read(put(tmp_path, "c.pcd", head + compressed_body(blocks, lzf=packed)))
        np.testing.assert_array_equal(got[:, 0], [1, 1, 1])
        np.testing.assert_array_equal(got[:, 1:], XYZ[:, 1:])

    def test_binary_compressed_with_rgb_and_intensity_blocks(self, tmp_path):
        rgb = np.full(3, rgb_float(0, 255, 0), "<f4")
        inten = np.array([0.5, 0.25, 1.0], "<f4")
        head = pcd_header("rgb x y z intensity", "4 4 4 4 4", "F F F F F", "1 1 1 1 1", 3,
                          "binary_compressed")  # fmt: skip
        body = compressed_body(columns(rgb, XYZ[:, 0], XYZ[:, 1], XYZ[:, 2], inten))
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "c.pcd", head + body)), XYZ)

    def test_binary_compressed_count_3_field_is_point_major(self, tmp_path):
        # PCL keeps a field's COUNT values together per point inside its block; pypcd4
        # assumes element-major blocks. The x, y, z blocks after it must land right.
        normals = np.arange(9, dtype="<f4").reshape(3, 3)
        head = pcd_header("normal x y z", "4 4 4 4", "F F F F", "3 1 1 1", 3,
                          "binary_compressed")  # fmt: skip
        body = compressed_body(columns(normals, XYZ[:, 0], XYZ[:, 1], XYZ[:, 2]))
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "c.pcd", head + body)), XYZ)

    def test_binary_compressed_padding_fields_are_not_in_the_data(self, tmp_path):
        # PCL's reader and writer leave "_" fields out of the compressed blocks.
        head = pcd_header("_ x y z _", "1 4 4 4 1", "U F F F U", "4 1 1 1 4", 3,
                          "binary_compressed")  # fmt: skip
        body = compressed_body(columns(XYZ[:, 0], XYZ[:, 1], XYZ[:, 2]))
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "c.pcd", head + body)), XYZ)

    def test_binary_compressed_organized_with_nan(self, tmp_path):
        pts = np.array([[0, 0, 1], [np.nan] * 3, [1, 0, 1], [1, 1, 1]], np.float32)
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 2, "binary_compressed", height=2)
        body = compressed_body(columns(pts[:, 0], pts[:, 1], pts[:, 2]))
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "c.pcd", head + body)), pts)

    def test_header_without_comment_version_or_viewpoint(self, tmp_path):
        head = b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
        head += b"POINTS 3\nDATA binary\n"
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + XYZ.tobytes())), XYZ)

    def test_header_with_an_unknown_line(self, tmp_path):
        # pypcd4 stops reading the header after ten lines; an extra key must not shift the data.
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary")
        head = head.replace(b"VERSION 0.7\n", b"VERSION 0.7\nSENSOR d435\n")
        np.testing.assert_array_equal(cloud.read(put(tmp_path, "a.pcd", head + XYZ.tobytes())), XYZ)


class TestBadPCD:
    HEAD = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary")

    @pytest.mark.parametrize(
        ("data", "match"),
        [
            (b"", "header ends before its DATA"),
            (HEAD[:60], "header ends before its DATA"),
            (b"PLY\nformat ascii 1.0\n", "not a PCD file"),
            (bytes(range(256)), "not a PCD file"),
            (b"VERSION 0.7\nFIELDS x \xff\n", "not text"),
            (HEAD + XYZ[:2].tobytes(), r"holds 24 bytes.*36"),
            (HEAD + XYZ.tobytes()[:-5], r"holds 31 bytes.*truncated"),
            (HEAD.replace(b"FIELDS x y z", b"FIELDS a b c") + XYZ.tobytes(), "no field 'x'"),
            (HEAD.replace(b"FIELDS x y z", b"FIELDS x x z") + XYZ.tobytes(), "repeats the field"),
            (HEAD.replace(b"SIZE 4 4 4", b"SIZE 4 4") + XYZ.tobytes(), "must agree"),
            (HEAD.replace(b"SIZE 4 4 4", b"SIZE 2 2 2") + XYZ.tobytes(), "unsupported TYPE F"),
            (HEAD.replace(b"POINTS 3", b"POINTS 2") + XYZ.tobytes(), r"WIDTH 3 x HEIGHT 1"),
            (HEAD.replace(b"DATA binary", b"DATA binery") + XYZ.tobytes(), "invalid PCD header"),
            (HEAD.replace(b"WIDTH 3", b"WIDTH three") + XYZ.tobytes(), "invalid PCD header"),
            (HEAD.replace(b"TYPE F F F", b"TYPE F Q F") + XYZ.tobytes(), "invalid PCD header"),
            (HEAD.replace(b"COUNT 1 1 1", b"COUNT 1 2 1") + XYZ.tobytes(), "'y' has COUNT 2"),
        ],
    )
    def test_binary_and_header_errors(self, tmp_path, data, match):
        path = put(tmp_path, "bad.pcd", data)
        with pytest.raises(CloudFormatError, match=match) as info:
            cloud.read(path)
        assert str(path) in str(info.value)

    @pytest.mark.parametrize(
        ("body", "match"),
        [
            (b"1 2 3\n4 5 6\n", "holds 2 points; the header declares 3"),
            (b"1 2 3\n4 5 6\n7 8 9\n1 1 1\n", "holds 4 points; the header declares 3"),
            (b"1 2 3\n4 5\n7 8 9\n", "does not parse"),
            (b"1 2 3\n4 x 6\n7 8 9\n", "does not parse"),
        ],
    )
    def test_ascii_errors(self, tmp_path, body, match):
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "ascii")
        with pytest.raises(CloudFormatError, match=match):
            cloud.read(put(tmp_path, "bad.pcd", head + body))

    def test_compressed_errors(self, tmp_path):
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary_compressed")
        blocks = columns(XYZ[:, 0], XYZ[:, 1], XYZ[:, 2])
        good = compressed_body(blocks)
        packed = lzf_literals(blocks)
        cases = [
            (good[:-4], "holds 34 compressed bytes; its size word says 38"),
            (b"\x01\x02", "cut before its size words"),
            (struct.pack("<II", len(packed), 28) + packed, "declares 28 uncompressed bytes"),
            (struct.pack("<II", len(packed), 36) + b"\xff" * len(packed), "corrupt"),
            (struct.pack("<II", 2, 36) + bytes([40, 0]), "corrupt"),
        ]
        for body, match in cases:
            with pytest.raises(CloudFormatError, match=match):
                cloud.read(put(tmp_path, "bad.pcd", head + body))

    def test_library_errors_are_chained(self, tmp_path):
        head = pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary_compressed")
        body = struct.pack("<II", 42, 36) + bytes([40, 0]) + b"\0" * 40
        with pytest.raises(CloudFormatError) as info:
            cloud.read(put(tmp_path, "bad.pcd", head + body))
        assert isinstance(info.value.__cause__, ValueError)

    def test_missing_file_is_invalid_input_not_format(self, tmp_path):
        with pytest.raises(InvalidInputError, match="cannot read") as info:
            cloud.read(tmp_path / "absent.pcd")
        assert not isinstance(info.value, CloudFormatError)

    @pytest.mark.parametrize("name", ["a.xyz", "a", "a.pcd.gz", "a.npz"])
    def test_unknown_suffix(self, tmp_path, name):
        with pytest.raises(InvalidInputError, match="unknown point-cloud suffix"):
            cloud.read(put(tmp_path, name, b"x"))
        with pytest.raises(InvalidInputError, match="unknown point-cloud suffix"):
            cloud.write(tmp_path / name, XYZ)


# ------------------------------------------------------------------- hand-written PLY files


def ply_header(fmt: str, n: int, props: str, extra: str = "") -> bytes:
    return (f"ply\nformat {fmt} 1.0\ncomment hand-written\nelement vertex {n}\n{props}{extra}"
            "end_header\n").encode("ascii")  # fmt: skip


FLOAT_XYZ = "property float x\nproperty float y\nproperty float z\n"


class TestHandWrittenPLY:
    def test_ascii(self, tmp_path):
        body = b"1 2 3\n-4.5 5.25 6\n7 -8 0.125\n"
        path = put(tmp_path, "a.ply", ply_header("ascii", 3, FLOAT_XYZ) + body)
        np.testing.assert_array_equal(cloud.read(path), XYZ)

    @pytest.mark.parametrize(("fmt", "order"), [("binary_little_endian", "<"),
                                                ("binary_big_endian", ">")])  # fmt: skip
    def test_binary_double_with_colour_and_faces(self, tmp_path, fmt, order):
        props = ("property double x\nproperty double y\nproperty double z\n"
                 "property uchar red\nproperty uchar green\nproperty uchar blue\n")  # fmt: skip
        faces = "element face 1\nproperty list uchar int vertex_indices\n"
        dt = np.dtype([(a, order + "f8") for a in "xyz"] + [(c, "u1") for c in ("r", "g", "b")])
        rec = np.zeros(3, dt)
        rec["x"], rec["y"], rec["z"] = XYZ.T
        rec["r"] = 200
        face = bytes([3]) + np.array([0, 1, 2], order + "i4").tobytes()
        path = put(tmp_path, "a.ply", ply_header(fmt, 3, props, faces) + rec.tobytes() + face)
        np.testing.assert_array_equal(cloud.read(path), XYZ)

    def test_ascii_with_nan(self, tmp_path):
        path = put(tmp_path, "a.ply", ply_header("ascii", 2, FLOAT_XYZ) + b"nan nan nan\n1 2 3\n")
        got = cloud.read(path)
        assert np.isnan(got[0]).all() and got[1].tolist() == [1, 2, 3]

    @pytest.mark.parametrize(
        ("data", "match"),
        [
            (b"", "not a valid PLY"),
            (b"plx\nformat ascii 1.0\n", "not a valid PLY"),
            (ply_header("binary_little_endian", 3, FLOAT_XYZ)[:40], "not a valid PLY"),
            (ply_header("binary_little_endian", 3, FLOAT_XYZ) + XYZ.tobytes()[:-1],
             "early end-of-file"),
            (ply_header("ascii", 3, FLOAT_XYZ) + b"1 2 3\n4 5 6\n", "early end-of-file"),
            (ply_header("ascii", 1, "property float a\nproperty float b\n") + b"1 2\n",
             r"no \['x', 'y', 'z'\]"),
            (b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n",
             "no 'vertex' element"),
            (ply_header("ascii", 1, "property list uchar float x\nproperty float y\n"
                        "property float z\n") + b"2 1 1 2 3\n", "not scalars"),
        ],
    )  # fmt: skip
    def test_errors(self, tmp_path, data, match):
        path = put(tmp_path, "bad.ply", data)
        with pytest.raises(CloudFormatError, match=match) as info:
            cloud.read(path)
        assert str(path) in str(info.value)


class TestNPY:
    def _npy(self, arr: np.ndarray) -> bytes:
        import io

        buf = io.BytesIO()
        np.save(buf, arr)
        return buf.getvalue()

    def test_float64_is_read_as_float32(self, tmp_path):
        got = cloud.read(put(tmp_path, "a.npy", self._npy(XYZ.astype(np.float64))))
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, XYZ)

    @pytest.mark.parametrize(
        ("data", "match"),
        [
            (b"\x93NUMPY garbage", "not a valid .npy"),
            (b"not numpy at all", "not a valid .npy"),
            ("truncated", "not a valid .npy"),
            ("2 columns", r"shape \(3, 2\)"),
            ("strings", "expected \\(N, 3\\) real numbers"),
        ],
    )
    def test_errors(self, tmp_path, data, match):
        if data == "truncated":
            data = self._npy(XYZ)[:-5]
        elif data == "2 columns":
            data = self._npy(XYZ[:, :2])
        elif data == "strings":
            data = self._npy(np.array([["a", "b", "c"]]))
        with pytest.raises(CloudFormatError, match=match):
            cloud.read(put(tmp_path, "bad.npy", data))


class TestWriteErrors:
    @pytest.mark.parametrize(
        ("name", "encoding"), [("a.pcd", "binary_big_endian"), ("a.ply", "binary_compressed"),
                               ("a.npy", "ascii"), ("a.pcd", "BINARY")],
    )  # fmt: skip
    def test_encoding_must_fit_the_format(self, tmp_path, name, encoding):
        with pytest.raises(InvalidInputError, match="is not valid for"):
            cloud.write(tmp_path / name, XYZ, encoding=encoding)

    @pytest.mark.parametrize(
        ("points", "match"),
        [
            (np.zeros((3, 2)), r"shape \(N, 3\), got \(3, 2\)"),
            (np.zeros(3), r"shape \(N, 3\), got \(3,\)"),
            (np.array([["a", "b", "c"]]), "real numbers"),
            ([[1, 2], [3]], "array of numbers"),
        ],
    )
    def test_points_must_be_n_by_3_numbers(self, tmp_path, points, match):
        with pytest.raises(InvalidInputError, match=match):
            cloud.write(tmp_path / "a.pcd", points)

    def test_unwritable_path(self, tmp_path):
        with pytest.raises(InvalidInputError, match="cannot write"):
            cloud.write(tmp_path / "no" / "such" / "dir" / "a.pcd", XYZ)


class TestShowCommand:
    def test_writes_a_png(self, tmp_path):
        from typer.testing import CliRunner

        from bridgenav.cli import app

        rng = np.random.default_rng(0)
        pts = rng.uniform(-1, 1, (5000, 3)).astype(np.float32)
        pts[:10] = np.nan
        cloud.write(tmp_path / "c.pcd", pts)
        out = tmp_path / "top.png"
        result = CliRunner().invoke(
            app, ["show", str(tmp_path / "c.pcd"), "--out", str(out), "--max-points", "1000"]
        )
        assert result.exit_code == 0, result.output
        assert "1000 of 4990 finite points" in result.output
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    @pytest.mark.parametrize(
        ("content", "out_name", "match"),
        [
            (b"not a cloud", "top.png", "not a PCD file"),
            (pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 1, "ascii") + b"nan nan nan\n",
             "top.png", "no finite points"),
            (pcd_header("x y z", "4 4 4", "F F F", "1 1 1", 1, "ascii") + b"1 2 3\n",
             "top.nosuchformat", "cannot write"),
        ],
    )  # fmt: skip
    def test_bad_input_exits_1_with_one_line(self, tmp_path, content, out_name, match):
        from typer.testing import CliRunner

        from bridgenav.cli import app

        path = put(tmp_path, "c.pcd", content)
        result = CliRunner().invoke(app, ["show", str(path), "--out", str(tmp_path / out_name)])
        assert result.exit_code == 1
        assert match in result.output
        assert "Traceback" not in result.output
