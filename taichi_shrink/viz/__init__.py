"""Off-screen rendering of the layer (MODEL.md §8): the pictures of the paper's Fig. 1, 4
and 6, PNG stills and H.264 MP4 movies. Rendering only reads the simulation state; the
simulation never imports this package.

- :mod:`.raster`: the Taichi rasterizer (convex polygons, anti-aliased lines);
- :mod:`.palette`: the strain palette and the fragment colours (numpy);
- :mod:`.frames`: :class:`FrameRenderer`, one frame per state in the modes
  ``strain``, ``cracks``, ``fragments``, ``lattice``;
- :mod:`.yuv`: RGB frames to the yuv420p planes a movie stores;
- :mod:`.movie`: :class:`MovieWriter`, :func:`write_png` and :class:`LiveOutput`, the
  observer the run loop drives;
- :mod:`.cli`: ``taichi-shrink render``.

Importing this package starts nothing; the rasterizer needs :func:`taichi_shrink.init`.
The names below are imported on first use.
"""

from __future__ import annotations

__all__ = ["FrameRenderer", "MODES", "LiveOutput", "MovieWriter", "write_png",
           "add_render_arguments", "cmd_render"]

_WHERE = {"FrameRenderer": "frames", "MODES": "frames", "LiveOutput": "movie",
          "MovieWriter": "movie", "write_png": "movie", "add_render_arguments": "cli",
          "cmd_render": "cli"}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
