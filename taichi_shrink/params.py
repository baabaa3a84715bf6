"""Every parameter of the model (MODEL.md §6, Table I) and of a run, in one typed object.

Units are CGS (cm, g, s, dyn); lengths are in units of the lattice spacing l = 1 cm and
the layer has unit thickness h = 1 cm.

A :class:`Params` is built from keyword arguments, from a TOML file whose keys are the
field names below (the same names as the ``taichi-shrink`` command-line options, with
``-`` for ``_``), or from both (:func:`load_params`: the file first, explicit values
override it). Every value is checked for its type and range when the object is made;
an unknown key is refused with the list of known ones.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

from .errors import ParameterError

__all__ = ["Params", "load_params", "build_params", "config_sources", "check_path", "PARAM_DOCS",
           "MAX_THREADS", "EDGE_TOL_MAX"]


def _affinity_cores() -> int:
    """CPU cores this process may run on [count] (its CPU affinity; the machine's count
    where the platform has none): :func:`taichi_shrink.runtime.cores`, without Taichi."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


#: the most CPU threads a run may ask for [count]: max(256, 4 x the cores this process may
#: run on). Taichi starts every one of them at ``init`` (one run asking for 100000 made
#: 32,320 threads, used up the kernel's PIDs and never progressed), and threads beyond the
#: cores only spin (:func:`taichi_shrink.runtime.init` warns)
MAX_THREADS = max(256, 4 * _affinity_cores())
#: the largest ``edge_tol`` [l]: it is a tolerance for degenerate Voronoi edges (MODEL §2
#: uses 1e-9 l). 0.1 l already takes 6% of the beams of an a = 0.8 lattice away (L = 30:
#: 2436 of 2583), 0.7 l half of them, 1.5 l all but a few, and 10 l gives non-finite geometry
EDGE_TOL_MAX = 0.1


def _meta(doc: str, unit: str = "", *, lo=None, hi=None, lo_open=False, hi_open=False,
          choices=None, physical=True, why: str = ""):
    """A field's metadata: help text, unit, allowed range or choices, whether it changes
    results (``physical``), and ``why``: a note on the range, added to its error message."""
    return {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open,
            "hi_open": hi_open, "choices": choices, "physical": physical, "why": why}


@dataclass(frozen=True)
class Params:
    """All parameters of one simulation.

    Field groups: lattice (``L``, ``a``, ``seed``, ``seeds``), material (``rho``, ``E``,
    ``G``, ``Y``, ``D_s``, ``zeta``), strength (``eps_th``, ``theta_th``, ``delta``,
    ``tension_only``), loading (``strain_rate``, ``until``, ``protocol`` …) and numerics
    (``dt``, ``integrator``, ``precision`` …). Each field's unit and allowed range is in
    :data:`PARAM_DOCS` and in ``taichi-shrink run --help``.
    """

    # --- lattice (MODEL §1) ---
    L: int = field(default=80, metadata=_meta("lattice size: L x L polygons", "l", lo=3))
    a: float = field(default=0.8, metadata=_meta(
        "structural disorder: side of the square the Voronoi seed is drawn in", "l", lo=0.0, hi=1.0))
    seed: int = field(default=0, metadata=_meta(
        "random seed of the lattice and of the beam thresholds", "", lo=0))
    seeds: str | None = field(default=None, metadata=_meta(
        "file of N x 2 Voronoi seeds (.npy, .csv, .txt) instead of the random lattice"))
    edge_tol: float = field(default=1e-9, metadata=_meta(
        f"shared Voronoi edges this long or shorter carry no beam (MODEL §2 choice); a tolerance for "
        f"degenerate edges: 0 <= edge_tol <= {EDGE_TOL_MAX:g}", "l", lo=0.0, hi=EDGE_TOL_MAX,
        why="l; a tolerance for degenerate Voronoi edges, MODEL §2 uses 1e-9 l; a larger one deletes "
            "real beams"))
    # --- material (MODEL §2, §3, Table I) ---
    rho: float = field(default=5.0, metadata=_meta("density", "g/cm^3", lo=0.0, lo_open=True))
    E: float = field(default=1e9, metadata=_meta("Young modulus of the beams", "dyn/cm^2", lo=0.0, lo_open=True))
    G: float = field(default=5e8, metadata=_meta(
        "shear modulus of the beams (MODEL §2 correction: G = E/2)", "dyn/cm^2", lo=0.0, lo_open=True))
    Y: float = field(default=1e9, metadata=_meta(
        "Young modulus of the polygons (contact stiffness)", "dyn/cm^2", lo=0.0))
    D_s: float = field(default=5e8, metadata=_meta("substrate spring constant", "dyn/cm", lo=0.0))
    zeta: float = field(default=1.0, metadata=_meta(
        "damping ratio of the substrate oscillator: gamma = 2 zeta sqrt(D_s / m_mean)", "", lo=0.0))
    contacts: bool = field(default=True, metadata=_meta(
        "repulsive contacts between polygons whose beam has broken (MODEL §3)"))
    # --- strength (MODEL §4) ---
    eps_th: float = field(default=0.03, metadata=_meta("mean breaking strain", "", lo=0.0, lo_open=True))
    theta_th: float = field(default=3.0, metadata=_meta(
        "mean breaking angle", "degree", lo=0.0, lo_open=True, hi=180.0))
    delta: float = field(default=0.0, metadata=_meta(
        "strength disorder: thresholds uniform on mean*(1 -/+ delta)", "", lo=0.0, hi=1.0))
    tension_only: bool = field(default=True, metadata=_meta(
        "only tension counts in the strain term of the breaking rule (MODEL §4 choice)"))
    # --- loading (MODEL §5) ---
    protocol: str = field(default="rate", metadata=_meta(
        "'rate': strain = strain_rate * t; 'relax': raise the strain in steps of relax_step "
        "and relax each step until the kinetic energy is below relax_tol", choices=("rate", "relax")))
    strain_rate: float = field(default=0.5, metadata=_meta(
        "shrinkage rate s of the natural beam length (protocol 'rate')", "1/s", lo=0.0, lo_open=True))
    until: float = field(default=0.05, metadata=_meta("final imposed strain", "", lo=0.0, lo_open=True, hi=0.5))
    relax_step: float = field(default=2e-4, metadata=_meta(
        "strain increment of protocol 'relax'", "", lo=0.0, lo_open=True))
    relax_tol: float = field(default=1e-6, metadata=_meta(
        "protocol 'relax': relaxed when kinetic energy < relax_tol * N * D_s * (relax_step * l)^2 / 2",
        "", lo=0.0, lo_open=True))
    relax_max_steps: int = field(default=200_000, metadata=_meta(
        "protocol 'relax': most time steps spent relaxing one strain increment", "", lo=1))
    elastic_speedup: float = field(default=1.0, metadata=_meta(
        "protocol 'rate': before the first break, while every beam's criterion is below "
        "elastic_below, the strain rises this many times faster (1: off; in a batch the fast "
        "stage ends for all samples at once, so batch and lone runs differ slightly)", "", lo=1.0, hi=1000.0))
    elastic_below: float = field(default=0.5, metadata=_meta(
        "criterion level up to which the elastic stage is fast-forwarded", "", lo=0.0, hi=1.0))
    # --- numerics (MODEL §5) ---
    dt: float = field(default=2e-6, metadata=_meta("time step", "s", lo=0.0, lo_open=True))
    integrator: str = field(default="gear5", metadata=_meta(
        "time integrator: fifth-order Gear predictor-corrector or velocity Verlet",
        choices=("gear5", "verlet")))
    precision: str = field(default="f64", metadata=_meta(
        "floating-point precision of the Taichi fields", choices=("f64", "f32")))
    record_every: float = field(default=2e-4, metadata=_meta(
        "strain interval between rows of the run file's history", "", lo=0.0, lo_open=True))
    check_every: int = field(default=200, metadata=_meta(
        "time steps between numerical-stability checks", "", lo=1))
    max_displacement: float = field(default=0.3, metadata=_meta(
        "a polygon displaced farther than this is taken as a numerical instability", "l",
        lo=0.0, lo_open=True))
    # --- runtime (do not change results; not part of the recorded physics) ---
    arch: str = field(default="cpu", metadata=_meta(
        "Taichi backend", choices=("cpu", "cuda"), physical=False))
    threads: int = field(default=0, metadata=_meta(
        f"CPU threads of the Taichi runtime (0: every core this process may run on, its CPU affinity; "
        f"at most max(256, 4 x those cores) = {MAX_THREADS})",
        "", lo=0, hi=MAX_THREADS, physical=False,
        why=f"{MAX_THREADS} = max(256, 4 x the {_affinity_cores()} cores this process may run on); "
            f"0 uses every core"))

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check(f, getattr(self, f.name)))

    # ------------------------------------------------------------------ helpers
    @classmethod
    def names(cls) -> list[str]:
        """All parameter names, in declaration order."""
        return [f.name for f in fields(cls)]

    def replace(self, **changes: Any) -> "Params":
        """A copy with some values changed (validated like the constructor)."""
        _refuse_unknown(changes, "keyword")
        return dataclasses.replace(self, **changes)

    def to_dict(self, physical_only: bool = False) -> dict[str, Any]:
        """The parameters as a plain dict; ``physical_only`` drops runtime options."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if not physical_only or f.metadata["physical"]}

    def to_json(self) -> str:
        """Canonical JSON of the parameters that determine a result (sorted keys)."""
        return json.dumps(self.to_dict(physical_only=True), sort_keys=True)

    @property
    def theta_th_rad(self) -> float:
        """Mean breaking angle in radians."""
        return math.radians(self.theta_th)

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> "Params":
        return load_params(path, **overrides)


PARAM_DOCS: dict[str, dict[str, Any]] = {f.name: dict(f.metadata) for f in fields(Params)}
_FIELDS = {f.name: f for f in fields(Params)}
_dataclass_init = Params.__init__


def _params_init(self, *args: Any, **kwargs: Any) -> None:
    """``Params(**values)``: keywords only, each a known parameter (a ParameterError
    naming the unknown ones, as a config file's unknown keys get), checked by
    ``__post_init__``."""
    if args:
        raise ParameterError(f"Params takes its parameters as keywords, Params(L=80, delta=0.3), or from a "
                             f"dict, Params(**values); got {len(args)} positional argument"
                             f"{'s' if len(args) > 1 else ''} ({', '.join(repr(a) for a in args)[:200]})")
    _refuse_unknown(kwargs, "parameter")
    _dataclass_init(self, **kwargs)


_params_init.__signature__ = inspect.signature(_dataclass_init)
Params.__init__ = _params_init


def _refuse_unknown(keys, what: str, source: str = "", also: Sequence[str] = ()) -> None:
    unknown = sorted(set(keys) - set(_FIELDS) - set(also))
    if unknown:
        where = f" in {source}" if source else ""
        raise ParameterError(
            f"unknown {what}{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}{where}; "
            f"known parameters: {', '.join(_FIELDS)}"
            + (f"; and for this command: {', '.join(also)}" if also else ""))


def _range_text(name: str, m: dict) -> str:
    parts = []
    if m["lo"] is not None:
        parts.append(f"{m['lo']:g} {'<' if m['lo_open'] else '<='} {name}")
    if m["hi"] is not None:
        parts.append(f"{name} {'<' if m['hi_open'] else '<='} {m['hi']:g}")
    if len(parts) == 2:
        return f"{m['lo']:g} {'<' if m['lo_open'] else '<='} {name} {'<' if m['hi_open'] else '<='} {m['hi']:g}"
    return parts[0] if parts else "any value"


def _refuse(name: str, message: str) -> ParameterError:
    """A ParameterError about parameter ``name`` (kept on it as ``parameter``, so that
    :func:`build_params` can say where the value came from)."""
    exc = ParameterError(message)
    exc.parameter = name
    return exc


def _check(f: dataclasses.Field, value: Any) -> Any:
    name, m = f.name, f.metadata
    typ = f.type if isinstance(f.type, str) else f.type.__name__
    if typ == "bool":
        if not isinstance(value, bool):
            raise _refuse(name, f"parameter {name!r} = {value!r} must be true or false")
        return value
    if typ == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise _refuse(name, f"parameter {name!r} = {value!r} must be an integer")
    elif typ == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _refuse(name, f"parameter {name!r} = {value!r} must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise _refuse(name, f"parameter {name!r} = {value!r} must be finite")
    elif typ == "str":
        if not isinstance(value, str):
            raise _refuse(name, f"parameter {name!r} = {value!r} must be a string")
    elif typ == "str | None":
        if value is not None and not isinstance(value, (str, Path)):
            raise _refuse(name, f"parameter {name!r} = {value!r} must be a file path")
        return None if value is None else str(value)
    if m["choices"] is not None and value not in m["choices"]:
        raise _refuse(name,
                      f"parameter {name!r} = {value!r} is not allowed; choose one of {', '.join(m['choices'])}")
    lo, hi = m["lo"], m["hi"]
    bad = ((lo is not None and (value < lo or (m["lo_open"] and value == lo)))
           or (hi is not None and (value > hi or (m["hi_open"] and value == hi))))
    if bad:
        why = f" ({m['why']})" if m.get("why") else ""
        raise _refuse(name, f"parameter {name!r} = {value!r} is out of range; allowed: {_range_text(name, m)}{why}")
    return value


def check_path(value: Any, name: str, what: str = "a file path") -> Path:
    """``value`` as a Path where it is one (a str or an os.PathLike), else a ParameterError
    naming the argument ``name`` and the value."""
    if isinstance(value, bool) or not isinstance(value, (str, os.PathLike)):
        raise ParameterError(f"parameter {name!r} = {value!r} must be {what} (a str or a pathlib.Path)")
    return Path(value)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; top-level keys with ``-`` spelled ``_`` (keys not checked). A key
    given twice in the two spellings (``strain-rate`` and ``strain_rate``) is refused."""
    p = check_path(path, "config")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ParameterError(f"config file {str(p)!r} cannot be read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"config file {str(p)!r} cannot be read: not UTF-8 text (byte "
                             f"0x{raw[exc.start]:02x} at position {exc.start}); TOML files are UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    out: dict[str, Any] = {}
    spelled: dict[str, str] = {}
    for k, v in data.items():
        key = k.replace("-", "_")
        if key in out:
            raise ParameterError(f"config file {str(p)!r} gives {key!r} twice, as {spelled[key]!r} and as "
                                 f"{k!r} (the same key in two spellings); give it once")
        out[key], spelled[key] = v, k
    return out


def read_toml(path: str | Path, extra: Sequence[str] = ()) -> dict[str, Any]:
    """Read a TOML config file into a dict of parameter values (keys checked); the keys
    named in ``extra`` (a command's other options) are allowed too and returned with them."""
    p = check_path(path, "config")
    data = load_toml(p)
    for k, v in data.items():
        if isinstance(v, dict) and k not in extra:
            raise ParameterError(f"config file {str(p)!r}: key {k!r} is a table; parameters are plain keys")
    _refuse_unknown(data, "key", f"config file {str(p)!r}", also=extra)
    return data


def build_params(values: Mapping[str, Any], sources: Mapping[str, str] | None = None) -> Params:
    """``Params(**values)``; where a value is refused and ``sources`` says where it was
    given (parameter name -> e.g. ``"config file 'c.toml'"``), the message begins with that
    place: ``config file 'c.toml': parameter 'delta' = 2 is out of range; ...``."""
    try:
        return Params(**values)
    except ParameterError as exc:
        where = (sources or {}).get(getattr(exc, "parameter", None))
        if where is None:
            raise
        raise _refuse(exc.parameter, f"{where}: {exc}") from None


def config_sources(config: str | Path, keys: Sequence[str]) -> dict[str, str]:
    """The ``sources`` of :func:`build_params` for the parameters ``keys`` read from the
    config file ``config``."""
    where = f"config file {str(Path(config))!r}"
    return {k: where for k in keys}


def load_params(config: str | Path | None = None, **overrides: Any) -> Params:
    """Parameters from defaults, then an optional TOML file, then explicit overrides.

    ``None`` values in ``overrides`` mean "not given" and are ignored. A value of the file
    that is refused is named with the file (:func:`build_params`).
    """
    values: dict[str, Any] = {}
    if config is not None:
        values.update(read_toml(config))
    given = {k: v for k, v in overrides.items() if v is not None}
    _refuse_unknown(given, "parameter")
    sources = config_sources(config, [k for k in values if k not in given]) if config is not None else {}
    values.update(given)
    return build_params(values, sources)
