"""The process protocol's frames: every message, both ways, is one safetensors file (docs/protocol.md).

    offset 0        8 bytes   N, the header's length, unsigned little-endian
    offset 8        N bytes   the header: a JSON object in UTF-8, maybe padded with spaces
    offset 8 + N    D bytes   the data: each tensor's bytes, C order, little-endian, at
                              [begin, end) of its "data_offsets"; D is the largest end (0 without tensors)

The header maps each tensor's name to {"dtype", "shape", "data_offsets"} and holds the
message's fields under "__metadata__", a JSON object of strings (safetensors' own rule).
A frame is byte for byte a safetensors file, so any safetensors library reads one.

`encode_frame` writes one; `read_frame(read)` reads one through `read(n)` (exactly n bytes
or an exception) and refuses anything that is not a well-formed frame with `MalformedFrame`,
saying what is wrong: a header length past `MAX_HEADER_BYTES` (text on the standard output
reads as a huge length), a header that is not a JSON object of the shape above, an unknown
dtype, a tensor whose byte range is not its shape's size, ranges that overlap or leave a gap,
a BOOL byte other than 0 or 1.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

# safetensors' dtype names and their NumPy equivalents (little-endian); the protocol itself
# uses F64, F32, I64 and BOOL, the others are read so that a reply in one is refused by name.
DTYPES: dict[str, np.dtype] = {
    "F64": np.dtype("<f8"), "F32": np.dtype("<f4"), "F16": np.dtype("<f2"),
    "I64": np.dtype("<i8"), "I32": np.dtype("<i4"), "I16": np.dtype("<i2"), "I8": np.dtype("i1"),
    "U64": np.dtype("<u8"), "U32": np.dtype("<u4"), "U16": np.dtype("<u2"), "U8": np.dtype("u1"),
    "BOOL": np.dtype("?"),
}
DTYPE_NAMES = {dtype: name for name, dtype in DTYPES.items()}
MAX_HEADER_BYTES = 16 * 1024**2  # a header lists a few dozen tensors: kilobytes
MAX_DATA_BYTES = 8 * 1024**3  # far above the paper's weights (51 MB) and any batch the suite sends
MAX_DIMS = 16
METADATA = "__metadata__"


class MalformedFrame(ValueError):
    """The bytes are not a well-formed frame (the message says what is wrong)."""


@dataclass
class Frame:
    metadata: dict[str, str] = field(default_factory=dict)
    tensors: dict[str, np.ndarray] = field(default_factory=dict)

    def get(self, key: str, default: str | None = None) -> str | None:
        return self.metadata.get(key, default)


def dtype_name(dtype) -> str:
    """The safetensors name of a NumPy dtype ("F64", "BOOL", ...), or ValueError."""
    d = np.dtype(dtype)
    d = d.newbyteorder("<") if d.byteorder == ">" else d
    if d not in DTYPE_NAMES:
        raise ValueError(f"dtype {np.dtype(dtype)} has no safetensors name; expected one of {sorted(DTYPES)}")
    return DTYPE_NAMES[d]


def encode_frame(metadata: Mapping[str, str], tensors: Mapping[str, np.ndarray] | None = None) -> bytes:
    """One frame: the metadata (every value a str) and the tensors, in the order given."""
    header: dict[str, object] = {METADATA: {}}
    for key, value in metadata.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise ValueError(f"frame metadata: keys and values must be str, got {key!r}: {value!r}")
        header[METADATA][key] = value
    blobs, offset = [], 0
    for name, value in (tensors or {}).items():
        if not isinstance(name, str) or not name or name == METADATA:
            raise ValueError(f"frame tensor name: expected a non-empty str other than {METADATA!r}, got {name!r}")
        a = np.asarray(value, order="C")  # (not ascontiguousarray: it makes a 0-d array 1-d)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        data = a.tobytes()
        header[name] = {"dtype": dtype_name(a.dtype), "shape": list(a.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 8)  # the data starts 8-byte aligned, as safetensors writes it
    return b"".join([struct.pack("<Q", len(text)), text, *blobs])


def _refuse_duplicates(pairs):
    keys = [k for k, _ in pairs]
    if len(keys) != len(set(keys)):
        raise MalformedFrame(f"frame header: duplicate key {next(k for k in keys if keys.count(k) > 1)!r}")
    return dict(pairs)


def _printable(raw: bytes) -> str:
    text = raw.decode("latin-1")
    return text if all(32 <= ord(c) < 127 or c in "\t\r\n" for c in text) else raw.hex(" ")


def parse_header(raw: bytes) -> tuple[dict[str, str], dict[str, tuple[np.dtype, tuple[int, ...], int, int]], int]:
    """(metadata, {name: (dtype, shape, begin, end)}, D) from a header's bytes, every rule checked."""
    try:
        header = json.loads(raw.decode("utf-8"), object_pairs_hook=_refuse_duplicates,
                            parse_constant=lambda c: (_ for _ in ()).throw(MalformedFrame(f"frame header: {c}")))
    except MalformedFrame:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise MalformedFrame(f"frame header: not a JSON object in UTF-8 ({exc}); it begins {_printable(raw[:40])!r}") from None
    if not isinstance(header, dict):
        raise MalformedFrame(f"frame header: expected a JSON object, got {type(header).__name__}")
    metadata = header.pop(METADATA, {})
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise MalformedFrame(f"frame header: {METADATA!r} must be an object of strings, got {metadata!r}"[:300])
    entries = {}
    for name, entry in header.items():
        if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
            raise MalformedFrame(f"frame header: tensor {name!r} must be an object with exactly \"dtype\", "
                                 f"\"shape\" and \"data_offsets\", got {entry!r}"[:300])
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if dtype not in DTYPES:
            raise MalformedFrame(f"frame header: tensor {name!r} has dtype {dtype!r}, not one of {sorted(DTYPES)}")
        if (not isinstance(shape, list) or len(shape) > MAX_DIMS
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
            raise MalformedFrame(f"frame header: tensor {name!r} has shape {shape!r}, expected a list of at most "
                                 f"{MAX_DIMS} integers >= 0")
        if (not isinstance(offsets, list) or len(offsets) != 2
                or not all(isinstance(o, int) and not isinstance(o, bool) for o in offsets)
                or not 0 <= offsets[0] <= offsets[1]):
            raise MalformedFrame(f"frame header: tensor {name!r} has data_offsets {offsets!r}, expected [begin, end] "
                                 "with 0 <= begin <= end")
        size = math.prod(shape) * DTYPES[dtype].itemsize
        if offsets[1] - offsets[0] != size:
            raise MalformedFrame(f"frame header: tensor {name!r} ({dtype}, shape {shape}) needs {size} bytes, its "
                                 f"data_offsets {offsets} hold {offsets[1] - offsets[0]}")
        entries[name] = (DTYPES[dtype], tuple(shape), offsets[0], offsets[1])
    position = 0  # the byte ranges tile [0, D): no gap, no overlap (safetensors' rule)
    for name, (_, _, begin, end) in sorted(entries.items(), key=lambda item: (item[1][2], item[1][3])):
        if begin != position:
            raise MalformedFrame(f"frame header: tensor {name!r} starts at byte {begin}, expected {position} (the "
                                 "tensors' byte ranges must follow each other without gap or overlap)")
        position = end
    if position > MAX_DATA_BYTES:
        raise MalformedFrame(f"frame header: declares {position} bytes of data, more than {MAX_DATA_BYTES}")
    return dict(metadata), entries, position


def read_frame(read: Callable[[int], bytes]) -> Frame:
    """Read one frame through `read(n)`, which returns exactly n bytes or raises (EOFError at the end)."""
    prefix = read(8)
    (length,) = struct.unpack("<Q", prefix)
    if length > MAX_HEADER_BYTES:
        raise MalformedFrame(f"frame: header length {length} is more than {MAX_HEADER_BYTES} bytes, so this is no "
                             f"frame (its first 8 bytes are {_printable(prefix)!r}: text written to the standard "
                             "output reads like this)")
    metadata, entries, data_length = parse_header(read(length) if length else b"")
    data = read(data_length) if data_length else b""
    tensors = {}
    for name, (dtype, shape, begin, end) in entries.items():
        a = np.frombuffer(data, dtype=dtype, count=math.prod(shape), offset=begin).reshape(shape)
        if dtype == np.dtype("?"):
            raw = np.frombuffer(data, dtype=np.uint8, count=end - begin, offset=begin)
            if raw.size and raw.max() > 1:
                raise MalformedFrame(f"frame: BOOL tensor {name!r} holds the byte {int(raw.max())}; expected 0 or 1")
        tensors[name] = a.astype(dtype.newbyteorder("="), copy=True)  # native order, writeable
    return Frame(metadata, tensors)


def read_frame_bytes(data: bytes) -> Frame:
    """A frame from bytes in memory (all of them, nothing more)."""
    position = 0

    def read(n: int) -> bytes:
        nonlocal position
        if position + n > len(data):
            raise EOFError(f"frame: {len(data)} bytes end before the {n} needed at byte {position}")
        chunk = data[position:position + n]
        position += n
        return chunk

    frame = read_frame(read)
    if position != len(data):
        raise MalformedFrame(f"frame: {len(data) - position} bytes after the end of the frame")
    return frame


__all__ = ["DTYPES", "DTYPE_NAMES", "Frame", "MAX_DATA_BYTES", "MAX_HEADER_BYTES", "METADATA", "MalformedFrame",
           "dtype_name", "encode_frame", "parse_header", "read_frame", "read_frame_bytes"]
