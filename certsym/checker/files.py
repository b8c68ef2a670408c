"""Reading the files the checker is given, within the limits (limits.py, docs/CERTIFICATE.md,
"Limits"): each a regular file (not a device, FIFO or directory; a FIFO is opened without
blocking) of bounded size; JSON without duplicate keys; TOML with its numbers read from their
text (decimals exact, never through a float); NPZ checked in its zip directory (members'
uncompressed sizes) and in each array's header before any array is read."""

import decimal
import io
import json
import os
import stat
import tomllib
import zipfile
from fractions import Fraction

import numpy as np

from .limits import MAX_FILE_BYTES, MAX_NPZ_BYTES, MAX_TOML_BYTES, Malformed
from .values import shown

EXPRESSION_TABLES = ("dynamics", "domain", "initial", "unsafe")   # their numbers become strings


def read_file(path, limit: int, what: str) -> bytes:
    """The bytes of the regular file at path, at most `limit` of them; Malformed otherwise."""
    name = f"{what} {shown(path)}"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except (OSError, ValueError) as exc:
        raise Malformed(f"{name}: cannot open ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise Malformed(f"{name}: not a regular file")
        if st.st_size > limit:
            raise Malformed(f"{name}: {st.st_size} bytes, over the checker's limit of {limit}")
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise Malformed(f"{name}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise Malformed(f"{name}: over the checker's limit of {limit} bytes")
    return data


def _unique(pairs: list) -> dict:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ValueError(f"duplicate key {shown(dup)!r}")
    return dict(pairs)


def read_json(path, what: str = "file") -> object:
    """A JSON file (at most MAX_FILE_BYTES, UTF-8, no object with a repeated key)."""
    data = read_file(path, MAX_FILE_BYTES, what)
    try:
        return json.loads(data.decode("utf-8"), object_pairs_hook=_unique)
    except (ValueError, RecursionError) as exc:
        raise Malformed(f"{what} {shown(path)}: not JSON ({shown(exc)[:200]})") from None


def raw_value(v, where: str):
    """A TOML value of an expression-valued table with its numbers as the strings of their text
    (integers exact, decimals as read by parse_float=Decimal): what certificates store."""
    if isinstance(v, str):
        return v
    if isinstance(v, bool) or not isinstance(v, (int, decimal.Decimal, list, dict)):
        raise Malformed(f"{where}: expected a number or an expression string, got {type(v).__name__} {shown(v)[:40]}")
    if isinstance(v, list):
        return [raw_value(x, f"{where}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, dict):
        return {k: raw_value(x, f"{where}.{k}") for k, x in v.items()}
    if isinstance(v, decimal.Decimal) and not v.is_finite():
        raise Malformed(f"{where}: {v} is not a finite number")
    try:
        return str(v)
    except ValueError:  # an integer of more than 4300 digits
        raise Malformed(f"{where}: a number too long to read") from None


def read_toml(path) -> tuple[bytes, dict]:
    """(the bytes, the table) of a system file; in the tables of EXPRESSION_TABLES numbers are
    replaced by their text (raw_value)."""
    data = read_file(path, MAX_TOML_BYTES, "system file")
    try:
        table = tomllib.loads(data.decode("utf-8"), parse_float=decimal.Decimal)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError) as exc:
        raise Malformed(f"system file {shown(path)}: not TOML ({shown(exc)[:200]})") from None
    for key in EXPRESSION_TABLES:
        if key in table:
            table[key] = raw_value(table[key], key)
    return data, table


def read_npz(data: bytes, what: str) -> dict:
    """The arrays of an NPZ file's bytes: every member a .npy file, names unique, their
    uncompressed sizes (zip directory) summing to at most MAX_NPZ_BYTES, each array's header
    (shape, dtype) matching its size, no objects; nothing is decompressed before these checks."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            if len(set(names)) != len(names) or not all(n.endswith(".npy") for n in names):
                raise Malformed(f"{what}: members must be .npy files with distinct names, got {shown(names)[:80]}")
            total = sum(i.file_size for i in infos)
            if total > MAX_NPZ_BYTES:
                raise Malformed(f"{what}: members decompress to {total} bytes, over the checker's limit of "
                                f"{MAX_NPZ_BYTES}")
            return {i.filename[:-4]: _npy(zf.read(i), f"{what}: key {shown(i.filename[:-4])!r}") for i in infos}
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError, NotImplementedError) as exc:
        raise Malformed(f"{what}: cannot read as NPZ ({type(exc).__name__}: {shown(exc)[:100]})") from None


def _npy(raw: bytes, what: str) -> np.ndarray:
    f = io.BytesIO(raw)
    version = np.lib.format.read_magic(f)
    header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = header(f)
    if dtype.hasobject or dtype.kind not in "fiu":
        raise Malformed(f"{what}: dtype {dtype} (numbers only)")
    count = 1
    for s in shape:
        count *= s
    if count * dtype.itemsize != len(raw) - f.tell():
        raise Malformed(f"{what}: header shape {shape} does not match its {len(raw) - f.tell()} bytes")
    return np.frombuffer(raw, dtype, count, f.tell()).reshape(shape, order="F" if fortran else "C")


def exact(arr: np.ndarray) -> list:
    """The exact values of a numeric array, flat (ValueError or OverflowError on NaN, inf)."""
    return [Fraction(x) for x in arr.ravel().tolist()]
