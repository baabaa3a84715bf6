"""Where an engine's fields lie in memory: each array's first element at its own cache set.

Taichi lays the fields created together out back to back in one block of memory, each
dense array right after the one before. When the arrays' lengths in bytes are multiples
of 4 KiB, as they are for layers of 2**k polygons (L = 256: 65,536 polygons) and for the
beam arrays, whose capacity (:func:`~taichi_shrink.engine.engine.capacity`) is a multiple
of a power of two, element i of every array of one element size then lies at the same
address modulo 4 KiB. The kernels read and write element i of many such arrays together
(a polygon's six Gear derivatives, its force, its constants), and those lines then all
compete for one set of the L1 data cache and one of the L2, and a load that follows a
store 4 KiB apart waits for it (4K aliasing). The L1 data caches of the machines measured
here have 64 sets of 64-byte lines, so addresses 4 KiB apart share a set (12-way, 48 KiB;
and 8-way, 32 KiB, on the AMD EPYC), and their L2s put addresses 128 KiB (16-way, 2 MiB)
or 64 KiB (8-way, 512 KiB) apart into one set.

:class:`StaggeredFields` creates the fields with a gap of whole cache lines before each
array, so that array k starts at cache line ``(k * STAGGER) % 64`` of a 4 KiB page: no two
of the first 64 arrays share a starting set. A gap is less than 4 KiB, so an engine's 46
arrays gain less than 184 KiB (90 KB at L = 80: 1,125 instead of 1,111 bytes per polygon).
Nothing else changes: the fields keep their shapes, and the kernels and results are the
same bit for bit.
"""

from __future__ import annotations

import math

import taichi as ti

__all__ = ["StaggeredFields", "LINE", "PAGE", "STAGGER", "element_bytes", "field_offsets"]

#: cache line [bytes]
LINE = 64
#: the L1 data cache's set period [bytes]: 64 sets of 64-byte lines
PAGE = 4096
#: lines between the starts of two consecutive arrays (odd: it visits all 64 slots)
STAGGER = 23

_PRIMITIVE_BYTES = {ti.i8: 1, ti.u8: 1, ti.i16: 2, ti.u16: 2, ti.i32: 4, ti.u32: 4, ti.f32: 4,
                    ti.i64: 8, ti.u64: 8, ti.f64: 8}


def element_bytes(dtype) -> int:
    """Bytes of one element of a field of ``dtype``: a primitive type, or a vector or
    matrix type of one."""
    if dtype in _PRIMITIVE_BYTES:
        return _PRIMITIVE_BYTES[dtype]
    n = int(getattr(dtype, "n", 1)) * (int(getattr(dtype, "m", 1)) if getattr(dtype, "ndim", 1) == 2 else 1)
    return n * element_bytes(dtype.dtype)


def field_offsets(fields) -> list[int]:
    """Byte offsets of ``fields`` (dense fields, materialized: after a kernel ran) within
    the block Taichi allocated for them."""
    return [int(f.snode.ptr.parent.offset_bytes_in_parent_cell) for f in fields]


class StaggeredFields:
    """Creates fields, as ``ti.field`` does, each array after a gap that starts it at a
    cache set of its own (module docstring). Create every field of one block with one
    instance, in one go: Taichi places the fields created between two kernel launches in
    one block, in order (a 0-d field lies between them, without a gap of its own).
    ``stagger=False`` creates them without gaps, for comparison."""

    def __init__(self, stagger: bool = True) -> None:
        self.stagger = bool(stagger)
        self.offset = 0          #: bytes of the block laid out so far
        self.pad_bytes = 0       #: bytes of the gaps
        self.fields: list = []   #: the arrays created (not the 0-d fields), in order
        self.starts: list[int] = []   #: where each of them starts in the block [bytes]
        self.element_sizes: list[int] = []   #: and the bytes of one of its elements

    def field(self, dtype, shape):
        """``ti.field(dtype, shape)``, after a gap that starts it at its cache set."""
        dims = (shape,) if isinstance(shape, int) else tuple(shape)
        align = element_bytes(getattr(dtype, "dtype", dtype))    # Taichi aligns to the scalar
        start = -(-self.offset // align) * align
        if dims and self.stagger:
            slot = (len(self.fields) * STAGGER) % (PAGE // LINE)
            target = start // PAGE * PAGE + slot * LINE
            if target < start:
                target += PAGE
            if target > self.offset:
                ti.field(ti.u8, target - self.offset)
                self.pad_bytes += target - self.offset
            start = target
        f = ti.field(dtype, shape)
        self.offset = start + element_bytes(dtype) * math.prod(dims)
        if dims:                 # a 0-d field lies between the arrays, in the same block
            self.fields.append(f)
            self.starts.append(start)
            self.element_sizes.append(element_bytes(dtype))
        return f
