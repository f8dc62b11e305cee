"""A cheap CDR codec for the types whose fields all have a fixed size (LowState, LowCmd, Odom; TimingStats).

The layout is derived from rosbags' parsed field definitions, as rosbags lays it out:
little-endian, a 4-byte encapsulation header, each primitive aligned to its own size
relative to the end of the header, no padding after the last field. Encoding is one
``struct`` pack (arrays passed in as their raw bytes); decoding is one structured-dtype
view of the bytes (``np.ndarray`` over the buffer) whose ``tolist()`` gives the field
values as rosbags gives them (Python int/float/bool scalars; read-only array views of the
payload's bytes, bools byte for byte). Anything the codec cannot do exactly as rosbags
does (an array of another dtype or shape, a big-endian payload, a length rosbags might
refuse) it declines with ``None``, and the caller goes the generic rosbags way.
"""
from __future__ import annotations

import math
import struct
import sys
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numpy as np

HEADER_LE = b"\x00\x01\x00\x00"  # CDR_LE encapsulation, options 0: what rosbags writes
TRAILING_OK = 3  # rosbags accepts up to 3 bytes after the last field (alignment padding)

# struct code of each CDR primitive (rosbags.serde.primitives uses the same); numpy reads the same codes
_CODES = {"bool": "?", "byte": "b", "char": "B", "int8": "b", "uint8": "B", "int16": "h", "uint16": "H",
          "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d"}
_FLOATS = ("float32", "float64")


@dataclass(frozen=True)
class Field:
    """One fixed-size field: its base type, element count (None: a scalar) and offset after the header."""

    name: str
    base: str
    count: int | None
    offset: int

    @property
    def code(self) -> str:
        return _CODES[self.base]

    @property
    def nbytes(self) -> int:
        return struct.calcsize(self.code) * (1 if self.count is None else self.count)

    @property
    def end(self) -> int:
        return self.offset + self.nbytes

    @property
    def dtype(self) -> np.dtype:
        return np.dtype("<" + self.code)


def layout(fielddefs: list) -> list[Field] | None:
    """The fields of a type at their CDR offsets, from rosbags' ``fielddefs[...][1]``;
    None if any field is not a fixed-size primitive or a fixed-length array of one."""
    out, pos = [], 0
    for name, (node, arg) in fielddefs:
        if node == 1 and arg[0] in _CODES:  # base type
            base, count = arg[0], None
        elif node == 3 and arg[0][0] == 1 and arg[0][1][0] in _CODES and arg[1] > 0:  # fixed array of a base type
            base, count = arg[0][1][0], arg[1]
        else:
            return None
        size = struct.calcsize(_CODES[base])
        pos = (pos + size - 1) // size * size  # aligned to the primitive's size
        out.append(Field(name, base, count, pos))
        pos = out[-1].end
    return out


def _struct_format(fields: list[Field]) -> str:
    """The ``struct`` format of a whole payload: header, scalars, arrays as raw bytes, zero padding."""
    parts, pos = ["<4s"], 0
    for f in fields:
        if f.offset > pos:
            parts.append(f"{f.offset - pos}x")
        parts.append(f.code if f.count is None else f"{f.nbytes}s")
        pos = f.end
    return "".join(parts)


def _float_runs(fields: list[Field]) -> list[tuple[np.dtype, int, int]]:
    """(dtype, offset, count) of each run of back-to-back float arrays of one float type."""
    runs: list[list] = []
    for f in fields:
        if f.base not in _FLOATS or f.count is None:
            continue
        last = runs[-1] if runs else None
        if last and last[0] == f.dtype and last[1] + last[2] * f.dtype.itemsize == f.offset:
            last[2] += f.count
        else:
            runs.append([f.dtype, f.offset, f.count])
    return [tuple(r) for r in runs]


def _record_dtype(fields: list[Field], runs: list[tuple[np.dtype, int, int]]) -> np.dtype:
    """The fields in order, then each float-array run as one more (overlapping) array field."""
    names = [f.name for f in fields] + [f"_run{i}" for i in range(len(runs))]
    formats = [f.dtype if f.count is None else (f.dtype, (f.count,)) for f in fields]
    formats += [(dtype, (n,)) for dtype, _, n in runs]
    offsets = [f.offset for f in fields] + [off for _, off, _ in runs]
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": fields[-1].end})


def _getter(names: list[str]):
    """A function of a message giving the tuple of its named fields' values."""
    if len(names) == 1:
        return lambda msg: (getattr(msg, names[0]),)
    return attrgetter(*names)


class FixedCodec:
    """Encode/decode one fixed-size message type exactly as rosbags does, or decline with None."""

    def __init__(self, cls: type, fields: list[Field]):
        self.cls = cls
        self.fields = fields
        self.size = 4 + fields[-1].end  # the CDR length of every message of the type
        self._lengths = range(self.size, self.size + TRAILING_OK + 1)
        self._get = _getter([f.name for f in fields])
        self._struct = struct.Struct(_struct_format(fields))
        # (index, dtype, shape, strides) of each array field as the encoder takes it
        self._arrays = tuple((i, f.dtype, (f.count,), (f.dtype.itemsize,)) for i, f in enumerate(fields)
                             if f.count is not None)
        runs = _float_runs(fields)
        self._record = _record_dtype(fields, runs)
        self._float_scalars = tuple(i for i, f in enumerate(fields) if f.base in _FLOATS and f.count is None)
        # (index in the record's values, zeros of its length) of each float-array run
        self._float_runs = tuple((len(fields) + k, np.zeros(n, dtype)) for k, (dtype, _, n) in enumerate(runs))

    def encode(self, msg: Any) -> bytes | None:
        """The payload's bytes; None unless every array is a contiguous 1-D ndarray of its field's
        dtype and length and every scalar packs (what rosbags copies byte for byte)."""
        try:
            vals = list(self._get(msg))
            for i, dtype, shape, strides in self._arrays:
                v = vals[i]
                if type(v) is not np.ndarray or v.dtype != dtype or v.shape != shape or v.strides != strides:
                    return None
                vals[i] = v.tobytes()
            return self._struct.pack(HEADER_LE, *vals)
        except Exception:  # noqa: BLE001 - rosbags' path then packs it or raises its own error
            return None

    def pack(self, *values: Any) -> bytes:
        """``encode``'s payload of the field values in field order, each array given as its raw bytes
        (``a.tobytes()`` of an array ``encode`` takes: contiguous, 1-D, the field's dtype and length).
        Unchecked, for a caller whose arrays are made for the type (a wrong length is padded or cut)."""
        return self._struct.pack(HEADER_LE, *values)

    def decode(self, raw: bytes) -> tuple[Any, bool] | None:
        """(message, every float finite) of a little-endian payload of an accepted length; None otherwise.
        The arrays view ``raw[4:]``, a copy of the body as rosbags makes (same alignment, read-only)."""
        if len(raw) not in self._lengths or not raw.startswith(HEADER_LE[:2]):
            return None
        vals = np.ndarray((), self._record, raw[4:]).tolist()
        return self.cls(*vals[:len(self.fields)]), self._finite(vals)

    def _finite(self, vals: tuple) -> bool:
        """Whether every float is finite: the scalars one by one, each float-array run in one dot
        with zeros (inf * 0 and nan * 0 are nan; finite values cannot overflow)."""
        for i in self._float_scalars:
            if not math.isfinite(vals[i]):
                return False
        for i, zeros in self._float_runs:
            if not math.isfinite(vals[i].dot(zeros)):
                return False
        return True


def build(cls: type, fielddefs: list) -> FixedCodec | None:
    """The codec of a type from rosbags' field definitions; None if it has a variable-size field
    (or the machine is big-endian, where rosbags byte-swaps)."""
    fields = layout(fielddefs)
    if not fields or sys.byteorder != "little":
        return None
    return FixedCodec(cls, fields)
