"""Run files: one HDF5 file per simulated sample, readable with h5py alone.

Layout (``N`` polygons, ``B`` beams, ``H`` history rows, ``S`` snapshots)::

    /                      attrs: format = "taichi-shrink run", format_version = 1,
                                  params (JSON: every physical parameter, plus the keys
                                  taichi_shrink_version, taichi_version, numpy_version),
                                  arch, complete = True, final_strain, steps;
                                  resumed_at (f64 array: the strains at which a run
                                  interrupted before went on from its checkpoint; absent
                                  for a run made in one go)
    lattice/seeds          (N, 2) f64   Voronoi seeds [cm]
    lattice/area           (N,)   f64   polygon area [cm^2]
    lattice/centroid       (N, 2) f64   initial centroid r_i^0 [cm]
    lattice/mass           (N,)   f64   m_i = rho h A_i [g]
    lattice/inertia        (N,)   f64   J_i, polar moment of inertia about the centroid [g cm^2]
    lattice/radius         (N,)   f64   equal-area radius R_i [cm]
    lattice/boundary       (N,)   bool  fixed boundary polygon
    lattice/vert_offset    (N+1,) i64   CSR offsets into lattice/verts
    lattice/verts          (V, 2) f64   polygon vertices, counter-clockwise [cm]
    beams/i, beams/j       (B,)   i32   the two polygons (i < j)
    beams/edge             (B, 2, 2) f64  end points of the shared Voronoi edge [cm]
    beams/l0               (B,)   f64   initial length [cm]
    beams/eps_th           (B,)   f64   breaking strain
    beams/theta_th         (B,)   f64   breaking angle [rad]
    beams/broken_at        (B,)   f64   imposed strain at which the beam broke; NaN: intact
    beams/broken_step      (B,)   i64   time step at which it broke; -1: intact
    history/step, time, strain, broken, broken_fraction, kinetic_energy   (H,)
    snapshots/strain       (S,)   f64   imposed strain of each stored state
    snapshots/displacement (S, N, 2) f64  u_i = r_i - r_i^0 [cm]
    snapshots/rotation     (S, N) f64   phi_i [rad]
    snapshots/beam_strain  (S, B) f64   eps_b of every beam (NaN where broken)

Files are written to a temporary name beside the target and renamed when complete, so a
file under the final name is always whole.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .atomic import atomic_write, why_not_a_folder
from .errors import InputFileError, NewerFormatError, OutputPathError, ParameterError
from .params import check_path

__all__ = ["RunData", "write_run", "read_run", "versions", "package_versions", "check_writable", "check_run_path",
           "check_run_name", "FORMAT", "FORMAT_VERSION", "READ_FORMAT_VERSIONS"]

FORMAT = "taichi-shrink run"
FORMAT_VERSION = 1
#: the format versions :func:`read_run` reads (a file without the attribute is taken as 1)
READ_FORMAT_VERSIONS = tuple(range(1, FORMAT_VERSION + 1))


def versions() -> dict[str, str]:
    """Versions of the software that makes a run file."""
    import taichi as ti
    from . import __version__
    return {"taichi_shrink_version": __version__,
            "taichi_version": ".".join(map(str, ti.__version__)),
            "numpy_version": np.__version__}


def package_versions(*packages: str) -> dict[str, str]:
    """``{name}_version`` of this package and of ``packages`` (distribution names), read
    from their installed metadata without importing them (derived files, such as the
    tables of ``analyze`` and ``report``, record what made them)."""
    from importlib import metadata
    from . import __version__
    out = {"taichi_shrink_version": __version__}
    for name in packages:
        try:
            out[f"{name}_version"] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[f"{name}_version"] = "not installed"
    return out


@dataclass
class RunData:
    """The content of one run file, as numpy arrays (see the module docstring)."""

    params: dict[str, Any]
    lattice: dict[str, np.ndarray]
    beams: dict[str, np.ndarray]
    history: dict[str, np.ndarray]
    snapshots: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    @property
    def broken_at(self) -> np.ndarray:
        return self.beams["broken_at"]

    @property
    def final_strain(self) -> float:
        return float(self.attrs.get("final_strain", self.history["strain"][-1]))


def check_writable(path: str | Path, what: str = "output file") -> Path:
    """Fail early, with a clear message, if ``path`` cannot be created."""
    if not str(path):       # Path("") is ".", a name the user never gave
        raise OutputPathError(f"{what} name '' is empty; give a file name")
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OutputPathError(f"{what} {str(p)!r} is a directory; give a file name")
    blocked = why_not_a_folder(parent)
    if blocked is not None:
        raise OutputPathError(f"{what} {str(p)!r} cannot be written: {blocked}")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"{what} {str(p)!r} cannot be written: {exc.strerror or exc}") from None
    if not os.access(parent, os.W_OK):
        raise OutputPathError(f"{what} {str(p)!r} cannot be written: no write permission in {str(parent)!r}")
    # os.access answers from the permission bits, which do not bind root, and knows nothing
    # of file systems that refuse new files (/proc, a full disk's quota): create one to see
    try:
        fd, probe = tempfile.mkstemp(prefix="." + p.name + ".", suffix=".probe", dir=parent)
    except OSError as exc:
        raise OutputPathError(f"{what} {str(p)!r} cannot be written: no file can be created in "
                              f"{str(parent)!r} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return p


#: the names a run file may end in (HDF5)
RUN_SUFFIXES = (".h5", ".hdf5")


def check_run_name(path: str | Path) -> Path:
    """A run file's name, checked without touching the file system: not empty, and an
    HDF5 name (``.h5`` or ``.hdf5``); raises ParameterError naming it."""
    check_path(path, "out", "a run file's path")
    if not str(path):       # Path("") is ".", a name the user never gave
        raise ParameterError(f"parameter 'out' = '' is empty; give the run file to write, a name ending in "
                             f"{' or '.join(RUN_SUFFIXES)}")
    p = Path(path)
    if p.suffix.lower() not in RUN_SUFFIXES:
        raise ParameterError(f"parameter 'out' = {str(p)!r} has the suffix {p.suffix!r}; a run file is "
                             f"HDF5: allowed {', '.join(RUN_SUFFIXES)}")
    return p


def check_run_path(path: str | Path) -> Path:
    """A run file's path: an HDF5 name (``.h5`` or ``.hdf5``) where a file can be created
    (its missing folders are made); raises ParameterError / OutputPathError naming it."""
    return check_writable(check_run_name(path), "run file")


def write_run(path: str | Path, data: RunData) -> Path:
    """Write ``data`` atomically to ``path`` (temporary file + rename)."""
    p = check_run_path(path)
    with atomic_write(p) as tmp:
        with h5py.File(tmp, "w", track_order=False) as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["params"] = json.dumps(data.params, sort_keys=True)
            for k, v in sorted(data.attrs.items()):
                f.attrs[k] = v
            for group, content in (("lattice", data.lattice), ("beams", data.beams),
                                   ("history", data.history), ("snapshots", data.snapshots)):
                g = f.create_group(group)
                for k in sorted(content):
                    g.create_dataset(k, data=np.asarray(content[k]))
            f.attrs["complete"] = True
    return p


_REQUIRED = {"lattice": ("seeds", "area", "boundary", "centroid", "mass", "vert_offset", "verts"),
             "beams": ("i", "j", "broken_at")}
#: the shape each dataset must have where the file holds it: numbers, or the sizes N
#: (polygons), B (beams), S (snapshots), N+1 and V (vertices: any number)
_SHAPES = {"lattice": {"seeds": ("N", 2), "area": ("N",), "centroid": ("N", 2), "mass": ("N",),
                       "inertia": ("N",), "radius": ("N",), "boundary": ("N",), "vert_offset": ("N+1",),
                       "verts": ("V", 2)},
           "beams": {"i": ("B",), "j": ("B",), "edge": ("B", 2, 2), "l0": ("B",), "eps_th": ("B",),
                     "theta_th": ("B",), "broken_at": ("B",), "broken_step": ("B",)},
           "snapshots": {"strain": ("S",), "displacement": ("S", "N", 2), "rotation": ("S", "N"),
                         "beam_strain": ("S", "B")}}
#: the datasets a run file holds only finite numbers in (``beams/broken_at`` is NaN for
#: the intact beams)
_FINITE = ("lattice/seeds", "lattice/area", "lattice/centroid", "lattice/mass", "lattice/verts",
           "beams/l0", "beams/eps_th", "beams/theta_th")
#: the dataset whose length sets each size, and what the size counts
_SIZES = {"N": ("lattice/area", "polygon"), "B": ("beams/i", "beam"), "S": ("snapshots/strain", "snapshot")}


def _check_shapes(f: h5py.File, p: Path, snapshots: bool) -> None:
    """An InputFileError naming the file and the dataset whose shape does not fit the
    others (``beams/broken_at`` of 5 values where ``beams/i`` has 264 beams)."""
    def shape(name: str) -> tuple[int, ...] | None:
        obj = f.get(name)
        return tuple(obj.shape) if isinstance(obj, h5py.Dataset) else None

    sizes: dict[str, int] = {}
    for key, (name, _) in _SIZES.items():
        have = shape(name)
        if have is not None and len(have) == 1:
            sizes[key] = have[0]
    if "N" in sizes:
        sizes["N+1"] = sizes["N"] + 1
    for group, datasets in _SHAPES.items():
        if group == "snapshots" and not snapshots:
            continue
        for name, want in datasets.items():
            have = shape(f"{group}/{name}")
            if have is None:
                continue
            dims = [sizes.get(d) if isinstance(d, str) else d for d in want]
            if len(have) == len(want) and all(w is None or h == w for h, w in zip(have, dims)):
                continue
            expected = "(" + ", ".join(str(d if w is None else w) for d, w in zip(want, dims)) \
                       + ("," if len(want) == 1 else "") + ")"
            notes = [f"one per {_SIZES[d][1]}, as {_SIZES[d][0]}" for d in dict.fromkeys(want)
                     if isinstance(d, str) and d in _SIZES and d in sizes and _SIZES[d][0] != f"{group}/{name}"]
            raise InputFileError(f"run file {str(p)!r} has dataset {group}/{name} of shape {have}; expected "
                                 f"{expected}" + (f" ({', '.join(notes)})" if notes else ""))


def _check_format_version(f: h5py.File, p: Path) -> None:
    """An InputFileError naming the file, its format version and the versions this package
    reads, where the file's is not one of them (a newer one: made by a newer taichi-shrink)."""
    from . import __version__
    v = f.attrs.get("format_version", 1)
    shown = v.item() if isinstance(v, np.generic) else v
    try:
        n = int(shown) if float(shown) == int(shown) else None
    except (TypeError, ValueError, OverflowError):
        n = None
    if n in READ_FORMAT_VERSIONS:
        return
    plural = "s" if len(READ_FORMAT_VERSIONS) > 1 else ""
    newer = n is not None and n > max(READ_FORMAT_VERSIONS)
    why = "it was made by a newer taichi-shrink; upgrade taichi-shrink to read it" if newer else "it cannot be read"
    error = NewerFormatError if newer else InputFileError
    raise error(f"run file {str(p)!r} has format version {shown!r}; this taichi-shrink ({__version__}) reads "
                f"format version{plural} {', '.join(map(str, READ_FORMAT_VERSIONS))}: {why}")


def read_run(path: str | Path, *, snapshots: bool = True) -> RunData:
    """Read a run file; raise :class:`InputFileError` naming the file if it is missing (or
    a directory), truncated, of a format version this package does not read (a newer
    one), incomplete, lacks a required dataset or holds one of the wrong shape."""
    check_path(path, "path", "a run file's path")
    if not str(path):       # Path("") is ".", a name the user never gave
        raise InputFileError("run file name '' is empty; give a run file (RUN.h5)")
    p = Path(path)
    if p.is_dir():
        raise InputFileError(f"run file {str(p)!r} is a directory, not a run file")
    if not p.exists():
        raise InputFileError(f"run file {str(p)!r} does not exist")
    if not p.is_file():
        raise InputFileError(f"run file {str(p)!r} is not a regular file")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise InputFileError(f"run file {str(p)!r} is not a readable HDF5 file (truncated or corrupt?): {exc}") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise InputFileError(f"run file {str(p)!r} is not a taichi-shrink run file")
        _check_format_version(f, p)
        if not bool(f.attrs.get("complete", False)):
            raise InputFileError(f"run file {str(p)!r} is incomplete")
        for group, names in _REQUIRED.items():
            for name in names:
                if f"{group}/{name}" not in f:
                    raise InputFileError(f"run file {str(p)!r} has no dataset {group}/{name}")
        _check_shapes(f, p, snapshots)
        try:
            params = json.loads(f.attrs["params"])
            out = RunData(
                params=params,
                lattice={k: v[()] for k, v in f["lattice"].items()},
                beams={k: v[()] for k, v in f["beams"].items()},
                history={k: v[()] for k, v in f["history"].items()} if "history" in f else {},
                snapshots=({k: v[()] for k, v in f["snapshots"].items()}
                           if snapshots and "snapshots" in f else {}),
                attrs={k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()
                       if k not in ("params",)},
                path=str(p))
        except (OSError, KeyError, ValueError) as exc:
            raise InputFileError(f"run file {str(p)!r} cannot be read: {exc}") from None
    for name in _FINITE:
        group, key = name.split("/")
        values = (out.lattice if group == "lattice" else out.beams).get(key)
        if values is not None and values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            raise InputFileError(f"run file {str(p)!r} has non-finite values in dataset {name} "
                                 f"({int(np.size(values) - np.isfinite(values).sum())} of {np.size(values)}); a "
                                 f"run file written by taichi-shrink has none there: the file is damaged")
    return out
