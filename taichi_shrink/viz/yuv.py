"""RGB frames to the planar YUV 4:2:0 (``yuv420p``) that H.264 movies store.

The conversion is ITU-R BT.601 in limited ("TV") range (the matrix ffmpeg's own rgb24 ->
yuv420p conversion uses by default; the movies are tagged ``smpte170m``, i.e. BT.601), in
its 8-bit integer form:

    Y  = 16  + ((  66 R + 129 G +  25 B + 128) >> 8)          per pixel
    Cb = 128 + (( -38 R -  74 G + 112 B + 128) >> 8)          per 2 x 2 block,
    Cr = 128 + (( 112 R -  94 G -  18 B + 128) >> 8)          R, G, B its means

(the block's means enter as sums: ``(... + 512) >> 10``). ``>>`` floors, so every value
lies in 16..235 (Y) and 16..240 (Cb, Cr). The planes are packed one after the other: Y
(H x W), then Cb and Cr (H/2 x W/2 each), H and W even.

:func:`rgb_to_yuv420p` runs a Taichi kernel when the Taichi runtime is up
(:func:`taichi_shrink.init`), and the numpy reference :func:`rgb_to_yuv420p_numpy`
otherwise (several times slower); both give the same bytes. A movie's frames need neither:
the rasterizer computes their planes while it resolves them (``Rasterizer.render(...,
yuv=...)``, with :func:`luma` and :func:`chroma`), and :func:`update_region` converts the
label's box again. Handing ffmpeg these planes instead of RGB halves the bytes piped per
frame and saves the encoder its own conversion (benchmarks/OPTIMISATION.md, entry 36).
"""

# no "from __future__ import annotations": Taichi reads kernel annotations as objects

import numpy as np
import taichi as ti

from .. import runtime
from ..errors import ParameterError

__all__ = ["rgb_to_yuv420p", "rgb_to_yuv420p_numpy", "yuv420p_size", "check_planes", "update_region",
           "luma", "chroma"]


def yuv420p_size(height: int, width: int) -> int:
    """Bytes of one yuv420p frame of height x width pixels (both even)."""
    return height * width + 2 * (height // 2) * (width // 2)


def check_planes(planes: np.ndarray, height: int, width: int) -> None:
    """Raise ParameterError unless ``planes`` can hold the yuv420p planes of a frame of
    height x width pixels: even sizes, a C-contiguous uint8 array of
    :func:`yuv420p_size` bytes."""
    n = yuv420p_size(height, width)
    if height % 2 or width % 2 or planes.dtype != np.uint8 or planes.shape != (n,) \
            or not planes.flags.c_contiguous:
        raise ParameterError(f"yuv planes of a {width} x {height} frame must be a C-contiguous uint8 array "
                             f"of {n} bytes (yuv420p: even width and height); got {planes.dtype} {planes.shape}")


def _check(rgb: np.ndarray) -> np.ndarray:
    f = np.asarray(rgb)
    if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3:
        raise ParameterError(f"a frame must be an (H, W, 3) uint8 array; got {f.dtype} {f.shape}")
    if f.shape[0] % 2 or f.shape[1] % 2:
        raise ParameterError(f"yuv420p needs even width and height; got {f.shape[1]} x {f.shape[0]} pixels")
    return np.ascontiguousarray(f)


def rgb_to_yuv420p_numpy(rgb: np.ndarray) -> np.ndarray:
    """The (H W 3/2,) uint8 yuv420p planes of an (H, W, 3) uint8 frame (numpy reference)."""
    f = _check(rgb).astype(np.int32)
    h, w = f.shape[:2]
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    y = 16 + ((66 * r + 129 * g + 25 * b + 128) >> 8)
    s = f.reshape(h // 2, 2, w // 2, 2, 3).sum(axis=(1, 3))       # 2 x 2 block sums
    sr, sg, sb = s[..., 0], s[..., 1], s[..., 2]
    cb = 128 + ((-38 * sr - 74 * sg + 112 * sb + 512) >> 10)
    cr = 128 + ((112 * sr - 94 * sg - 18 * sb + 512) >> 10)
    return np.concatenate([y.ravel(), cb.ravel(), cr.ravel()]).astype(np.uint8)


@ti.func
def luma(r, g, b):
    """Y of one pixel (i32 R, G, B in 0..255)."""
    return 16 + ((66 * r + 129 * g + 25 * b + 128) >> 8)


@ti.func
def chroma(sr, sg, sb):
    """(Cb, Cr) of a 2 x 2 block from its sums of R, G, B (i32)."""
    return 128 + ((-38 * sr - 74 * sg + 112 * sb + 512) >> 10), \
        128 + ((112 * sr - 94 * sg - 18 * sb + 512) >> 10)


@ti.kernel
def _yuv420p(rgb: ti.types.ndarray(dtype=ti.u8, ndim=1), out: ti.types.ndarray(dtype=ti.u8, ndim=1),
             h: ti.i32, w: ti.i32):
    hc = h // 2
    wc = w // 2
    # one pair of rows per block of 512 iterations (Taichi's CPU backend hands out loops
    # in blocks of at least 512: see raster._SPREAD), the other iterations idle
    for t in range(hc * 512):
        if t % 512 == 0:
            cy = t // 512
            for cx in range(wc):
                sr = 0
                sg = 0
                sb = 0
                for dy, dx in ti.static(ti.ndrange(2, 2)):
                    p = (2 * cy + dy) * w + 2 * cx + dx
                    r = ti.cast(rgb[3 * p], ti.i32)
                    g = ti.cast(rgb[3 * p + 1], ti.i32)
                    b = ti.cast(rgb[3 * p + 2], ti.i32)
                    out[p] = ti.cast(luma(r, g, b), ti.u8)
                    sr += r
                    sg += g
                    sb += b
                cb, cr = chroma(sr, sg, sb)
                c = cy * wc + cx
                out[h * w + c] = ti.cast(cb, ti.u8)
                out[h * w + hc * wc + c] = ti.cast(cr, ti.u8)


def rgb_to_yuv420p(rgb: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The (H W 3/2,) uint8 yuv420p planes of an (H, W, 3) uint8 frame: the Taichi kernel
    when the runtime is up, else :func:`rgb_to_yuv420p_numpy`. ``out``: a C-contiguous
    uint8 array of that length to write into (:func:`check_planes`; a new array when None)."""
    f = _check(rgb)
    if out is not None:
        check_planes(out, *f.shape[:2])
    if runtime.current() is None:
        planes = rgb_to_yuv420p_numpy(f)
        if out is None:
            return planes
        out[:] = planes
        return out
    if out is None:
        out = np.empty(yuv420p_size(*f.shape[:2]), dtype=np.uint8)
    _yuv420p(f.reshape(-1), out, f.shape[0], f.shape[1])
    return out


def update_region(rgb: np.ndarray, planes: np.ndarray, y0: int, y1: int, x0: int, x1: int) -> None:
    """Convert rows y0..y1-1, columns x0..x1-1 of the (H, W, 3) frame ``rgb`` again into
    its yuv420p ``planes`` (after drawing over that region); the bounds are widened to even
    numbers (numpy: meant for small regions such as a label)."""
    h, w = rgb.shape[:2]
    y0, x0 = max(0, y0) & ~1, max(0, x0) & ~1
    y1, x1 = min(h, y1 + (y1 & 1)), min(w, x1 + (x1 & 1))
    if y1 <= y0 or x1 <= x0:
        return
    part = rgb_to_yuv420p_numpy(rgb[y0:y1, x0:x1])
    ph, pw = y1 - y0, x1 - x0
    planes[:h * w].reshape(h, w)[y0:y1, x0:x1] = part[:ph * pw].reshape(ph, pw)
    hc, wc, n = h // 2, w // 2, ph * pw // 4
    for k in range(2):
        plane = planes[h * w + k * hc * wc:h * w + (k + 1) * hc * wc].reshape(hc, wc)
        plane[y0 // 2:y1 // 2, x0 // 2:x1 // 2] = part[ph * pw + k * n:ph * pw + (k + 1) * n].reshape(ph // 2, pw // 2)
