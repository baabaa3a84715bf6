"""The definition of a sweep: base parameters, swept axes, samples and a base seed.

A sweep is the Cartesian product of its **axes** (parameter -> list of values, e.g.
``delta -> [0, 0.3, 0.65]``) times ``samples`` independent samples per point. Every
(point, sample) is one run with

* a **seed** drawn deterministically from the base seed: the entropy of
  ``numpy.random.SeedSequence([base_seed, sample, *point_key])`` gives a 32-bit integer,
  where ``point_key`` is four 32-bit words of the SHA-256 of the point's values
  (canonical JSON). A run's seed therefore depends on its parameter values and sample
  index only, not on the order or number of the other points; any run can be repeated
  alone with ``taichi-shrink run --seed SEED ...`` (:meth:`RunSpec.command`);
* a **file name** made of the swept values and the sample index, e.g.
  ``delta=0.300_a=0.800_s003.h5`` (:func:`run_name`).

The swept parameter ``delta`` is always an axis (with one value if only one is given),
so run files are always named by δ. ``seed`` cannot be swept: it comes from the base
seed. Runtime options (``arch``, ``threads``) are not part of the definition.

LIST syntax (:func:`parse_list`): comma-separated values ``0,0.3,0.65``, or
``start:stop:step`` with the stop included when it lies on the grid (within a relative
1e-9 of a step), values rounded to 12 significant digits (so ``0:1:0.1`` gives exactly
0.3, not 0.30000000000000004).

The **manifest** ``sweep.json`` in the sweep folder records the definition and every
run (file, point, sample, seed). A different definition pointed at the same folder is
refused (:func:`check_directory`), naming what differs; nothing is written then.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..errors import InputFileError, OutputPathError, ParameterError
from ..atomic import atomic_write
from ..params import Params, load_toml

__all__ = ["SweepSpec", "RunSpec", "parse_list", "run_name", "format_value", "run_seed",
           "load_sweep_config", "check_directory", "write_manifest", "read_manifest",
           "MANIFEST", "MANIFEST_FORMAT", "MANIFEST_VERSION", "NOT_SWEPT", "RUNTIME",
           "MAX_POINTS"]

#: file name of the manifest in a sweep folder
MANIFEST = "sweep.json"
MANIFEST_FORMAT = "taichi-shrink sweep"
MANIFEST_VERSION = 1
#: parameters that cannot be axes: the seed comes from the base seed
NOT_SWEPT = ("seed",)
#: runtime options: not part of the definition, never swept
RUNTIME = tuple(f.name for f in dataclasses.fields(Params) if not f.metadata["physical"])
#: the most values one LIST may expand to, and the most runs a sweep may hold
MAX_POINTS = 100_000

_FIELDS = {f.name: f for f in dataclasses.fields(Params)}
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def option_name(name: str) -> str:
    """The command-line spelling of parameter ``name`` (``strain_rate`` -> ``--strain-rate``)."""
    return "--" + name.replace("_", "-")


def _type_of(name: str) -> str:
    t = _FIELDS[name].type
    return t if isinstance(t, str) else t.__name__


# ---------------------------------------------------------------------- LISTs
def _round(v: float) -> float:
    return float(f"{v:.12g}")


def _scalar(name: str, text: str, option: str) -> Any:
    typ = _type_of(name)
    t = text.strip()
    if typ == "bool":
        if t.lower() in _TRUE:
            return True
        if t.lower() in _FALSE:
            return False
        raise ParameterError(f"option {option!r}: value {t!r} must be true or false")
    if typ == "int":
        try:
            return int(t)
        except ValueError:
            try:
                v = float(t)
            except ValueError:
                v = math.nan
            if math.isfinite(v) and v.is_integer():
                return int(v)
            raise ParameterError(f"option {option!r}: value {t!r} must be an integer") from None
    if typ == "float":
        try:
            v = float(t)
        except ValueError:
            raise ParameterError(f"option {option!r}: value {t!r} must be a number") from None
        if not math.isfinite(v):
            raise ParameterError(f"option {option!r}: value {t!r} must be finite")
        return v
    return t


def parse_list(name: str, text: str | Sequence[Any], *, option: str | None = None) -> list[Any]:
    """Parse a LIST for parameter ``name``: ``a,b,c`` or ``start:stop:step``.

    ``text`` may also be a sequence of values already (from a TOML array). Values are
    converted to the parameter's type; the range check is done when the run parameters
    are made (:meth:`SweepSpec.runs`). Raises :class:`ParameterError` naming ``option``
    (default ``--name``) for a malformed LIST, an empty one, a zero or wrong-signed step
    or a repeated value.
    """
    if name not in _FIELDS:
        raise ParameterError(f"unknown parameter {name!r}; known parameters: {', '.join(_FIELDS)}")
    option = option or option_name(name)
    typ = _type_of(name)
    allowed = ("comma-separated values like 0,0.3,0.65 or start:stop:step like 0:1:0.1"
               if typ in ("int", "float") else "comma-separated values")
    if not isinstance(text, str):
        vals = list(text)
        if not vals:
            raise ParameterError(f"option {option!r} is an empty list; give one or more values")
        return _no_repeats([_from_toml(name, v, option) for v in vals], option)
    t = text.strip()
    if not t:
        raise ParameterError(f"option {option!r} is empty; allowed: {allowed}")
    if ":" in t and typ in ("int", "float"):
        parts = t.split(":")
        if len(parts) != 3 or not all(p.strip() for p in parts):
            raise ParameterError(f"option {option!r} = {text!r} is malformed; a range is start:stop:step "
                                 f"(three numbers), e.g. 0:1:0.1")
        start, stop, step = (_scalar(name, p, option) for p in parts)
        if step == 0:
            raise ParameterError(f"option {option!r} = {text!r}: the step must not be 0")
        if (stop - start) * step < 0:
            raise ParameterError(f"option {option!r} = {text!r}: the step {step:g} goes away from the stop "
                                 f"{stop:g}; use a step of the other sign")
        n = int(math.floor((stop - start) / step + 1e-9)) + 1
        if n > MAX_POINTS:
            raise ParameterError(f"option {option!r} = {text!r} expands to {n} values; at most {MAX_POINTS}")
        vals = [start + k * step for k in range(n)]
        return _no_repeats([int(v) for v in vals] if typ == "int" else [_round(v) for v in vals], option)
    parts = t.split(",")
    if any(not p.strip() for p in parts):
        raise ParameterError(f"option {option!r} = {text!r} is malformed (an empty item); allowed: {allowed}")
    return _no_repeats([_scalar(name, p, option) for p in parts], option)


def _from_toml(name: str, v: Any, option: str) -> Any:
    """One value of a TOML array, converted to the type of parameter ``name``."""
    typ = _type_of(name)
    if isinstance(v, (list, dict)):
        raise ParameterError(f"option {option!r}: value {v!r} is not a single value")
    if isinstance(v, bool):
        if typ != "bool":
            raise ParameterError(f"option {option!r}: value {v!r} must be {'a number' if typ != 'str' else 'a string'}")
        return v
    if isinstance(v, (int, float)) and typ in ("int", "float"):
        if typ == "int" and not float(v).is_integer():
            raise ParameterError(f"option {option!r}: value {v!r} must be an integer")
        return int(v) if typ == "int" else float(v)
    return _scalar(name, str(v), option)


def _no_repeats(vals: list[Any], option: str) -> list[Any]:
    seen = []
    for v in vals:
        if any(_same(v, s) for s in seen):
            raise ParameterError(f"option {option!r}: value {v!r} is given twice")
        seen.append(v)
    return vals


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    return a == b


# ---------------------------------------------------------------- names, seeds
def format_value(v: Any) -> str:
    """A value as it appears in a run-file name: floats with at least 3 decimals (as many
    as needed to be exact, up to 12), scientific outside [1e-3, 1e4); ints, bools plain;
    strings reduced to ``[A-Za-z0-9.+-]``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e4:
            for d in range(3, 13):
                s = f"{v:.{d}f}"
                if float(s) == v:
                    return s
            return f"{v:.12f}"
        mant, exp = f"{v:.11e}".split("e")
        return f"{mant.rstrip('0').rstrip('.')}e{int(exp):+03d}"
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", str(v)).strip("-") or "x"


def run_name(point: Mapping[str, Any], sample: int, samples: int) -> str:
    """File name of one run: ``name=value`` for each axis, then ``s<sample>.h5``."""
    width = max(3, len(str(max(samples - 1, 0))))
    parts = [f"{k}={format_value(v)}" for k, v in point.items()]
    parts.append(f"s{sample:0{width}d}")
    return "_".join(parts) + ".h5"


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def run_seed(base_seed: int, point: Mapping[str, Any], sample: int) -> int:
    """The seed of sample ``sample`` at ``point`` (see the module docstring)."""
    digest = hashlib.sha256(_canonical(dict(point)).encode()).digest()
    key = [int.from_bytes(digest[4 * k:4 * k + 4], "little") for k in range(4)]
    ss = np.random.SeedSequence([int(base_seed), int(sample), *key])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


# ---------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunSpec:
    """One (point, sample) of a sweep."""

    index: int                    #: position in the sweep's run list
    name: str                     #: file name in the sweep folder
    point: dict[str, Any]         #: the swept values
    sample: int                   #: sample index 0 .. samples-1
    seed: int                     #: the run's seed
    params: Params                #: every parameter of the run

    def command(self) -> str:
        """A ``taichi-shrink run`` command that repeats this run alone."""
        default = Params()
        parts = ["taichi-shrink", "run"]
        for name, value in self.params.to_dict().items():
            if name in RUNTIME or value == getattr(default, name):
                continue
            opt = option_name(name)
            if isinstance(value, bool):
                parts.append(opt if value else "--no-" + opt[2:])
            else:
                parts += [opt, repr(value) if isinstance(value, float) else str(value)]
        parts += ["--out", self.name]
        return " ".join(parts)


@dataclass(frozen=True)
class SweepSpec:
    """A sweep definition.

    Parameters
    ----------
    base : the parameters shared by every run (its ``seed`` and the swept parameters'
        values are not used).
    axes : swept parameter -> values. They are put in a fixed order (``delta`` first, then
        the :class:`Params` field order; the last varies fastest); ``delta`` is added with
        the base value if absent.
    samples : runs per point (>= 1).
    base_seed : the seed every run's seed is drawn from (>= 0).
    """

    base: Params
    axes: tuple[tuple[str, tuple[Any, ...]], ...]
    samples: int
    base_seed: int = 0
    _runs: list = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def make(cls, base: Params, axes: Mapping[str, Sequence[Any]] | Iterable[tuple[str, Sequence[Any]]],
             samples: int, base_seed: int = 0) -> "SweepSpec":
        """Check and normalise a definition (values converted to the parameters' types,
        axes in a fixed order, ``delta`` always among them); raises
        :class:`ParameterError` naming the option."""
        items = list(axes.items()) if isinstance(axes, Mapping) else list(axes)
        ax: dict[str, tuple] = {}
        for name, values in items:
            if name not in _FIELDS:
                raise ParameterError(f"unknown parameter {name!r}; known parameters: {', '.join(_FIELDS)}")
            if name in NOT_SWEPT:
                raise ParameterError(f"option {option_name(name)!r} cannot be swept: each run's seed is drawn "
                                     f"from the base seed; use --samples K and --base-seed S")
            values = tuple(values)
            if name in RUNTIME and len(values) > 1:
                raise ParameterError(f"option {option_name(name)!r} is a runtime option that does not change "
                                     f"results; it cannot be swept (give one value)")
            if not values:
                raise ParameterError(f"option {option_name(name)!r} is an empty list; give one or more values")
            values = tuple(_no_repeats([_from_toml(name, v, option_name(name)) for v in values],
                                       option_name(name)))
            ax[name] = values
        if "delta" not in ax:
            ax["delta"] = (base.delta,)
        # runtime options with one value go to the base
        for name in RUNTIME:
            if name in ax:
                base = base.replace(**{name: ax.pop(name)[0]})
        order = ["delta"] + [f.name for f in dataclasses.fields(Params) if f.name != "delta"]
        axes_t = tuple((k, ax[k]) for k in order if k in ax)
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)):
            raise ParameterError(f"option '--samples' = {samples!r} must be an integer (>= 1, runs per "
                                 f"parameter point)")
        if samples < 1:
            raise ParameterError(f"option '--samples' = {samples!r} is out of range; allowed: an integer >= 1 "
                                 f"(runs per parameter point)")
        if isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer)):
            raise ParameterError(f"option '--base-seed' = {base_seed!r} must be an integer (>= 0)")
        if base_seed < 0:
            raise ParameterError(f"option '--base-seed' = {base_seed!r} is out of range; allowed: an integer >= 0")
        n_runs = math.prod(len(v) for _, v in axes_t) * int(samples)
        if n_runs > MAX_POINTS:
            raise ParameterError(f"the sweep holds {n_runs} runs; at most {MAX_POINTS} (fewer values or samples)")
        spec = cls(base=base, axes=axes_t, samples=int(samples), base_seed=int(base_seed))
        spec.runs()   # validates every value against the parameter ranges
        return spec

    # ------------------------------------------------------------ derived
    @property
    def axis_names(self) -> list[str]:
        return [k for k, _ in self.axes]

    def points(self) -> list[dict[str, Any]]:
        """Every parameter point (dict of swept values), the last axis varying fastest."""
        names = self.axis_names
        return [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in self.axes))]

    def runs(self) -> list[RunSpec]:
        """Every run: points in order, samples within each point."""
        if self._runs is not None:
            return self._runs
        out, names = [], set()
        base = self.base
        for point in self.points():
            try:
                pbase = base.replace(**point)
            except ParameterError as exc:
                raise ParameterError(f"{exc} (a value of a swept option)") from None
            for s in range(self.samples):
                seed = run_seed(self.base_seed, point, s)
                name = run_name(point, s, self.samples)
                if name in names:
                    raise ParameterError(f"two runs of the sweep would share the file name {name!r}; "
                                         f"the swept values must differ in their printed form")
                names.add(name)
                out.append(RunSpec(index=len(out), name=name, point=dict(point), sample=s, seed=seed,
                                   params=pbase.replace(seed=seed)))
        object.__setattr__(self, "_runs", out)
        return out

    def definition(self) -> dict[str, Any]:
        """The definition as plain JSON data (what the manifest records and compares)."""
        base = self.base.to_dict(physical_only=True)
        for k in (*NOT_SWEPT, *self.axis_names):
            base.pop(k, None)
        return {"base": base, "axes": {k: list(v) for k, v in self.axes},
                "samples": self.samples, "base_seed": self.base_seed}

    @classmethod
    def from_definition(cls, d: Mapping[str, Any], runtime: Mapping[str, Any] | None = None) -> "SweepSpec":
        """Rebuild a spec from :meth:`definition` output (e.g. a manifest)."""
        base = Params(**dict(d["base"]), **dict(runtime or {}))
        return cls.make(base, {k: v for k, v in d["axes"].items()}, d["samples"], d["base_seed"])

    def differences(self, other: Mapping[str, Any]) -> list[str]:
        """What differs between this definition and ``other`` (a definition dict)."""
        mine = json.loads(_canonical(self.definition()))
        theirs = json.loads(_canonical(dict(other)))
        out = []
        for key in ("samples", "base_seed"):
            if mine.get(key) != theirs.get(key):
                out.append(f"{'--samples' if key == 'samples' else '--base-seed'} {mine.get(key)} here, "
                           f"{theirs.get(key)} there")
        ma, ta = mine.get("axes", {}), theirs.get("axes", {})
        for k in sorted(set(ma) | set(ta)):
            if ma.get(k) != ta.get(k):
                here = ",".join(map(str, ma[k])) if k in ma else "not swept"
                there = ",".join(map(str, ta[k])) if k in ta else "not swept"
                out.append(f"{option_name(k)} {here} here, {there} there")
        mb, tb = mine.get("base", {}), theirs.get("base", {})
        for k in sorted(set(mb) | set(tb)):
            if k in ma or k in ta:
                continue
            if mb.get(k) != tb.get(k):
                out.append(f"{option_name(k)} {mb.get(k)!r} here, {tb.get(k)!r} there")
        return out

    def manifest(self, batches: Sequence[Sequence[str]] | None = None,
                 batch_dependent: bool = False) -> dict[str, Any]:
        """The manifest: format, definition, every run (file, point, sample, seed, command)
        and, if given, the batches the runs are simulated in (lists of file names)."""
        from .. import __version__
        where = {n: k for k, b in enumerate(batches or []) for n in b}
        out = {"format": MANIFEST_FORMAT, "format_version": MANIFEST_VERSION,
               "taichi_shrink_version": __version__,
               "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               "definition": self.definition(),
               "seed_rule": "SeedSequence([base_seed, sample, *sha256(point JSON)[:16] as 4 uint32])"
                            ".generate_state(1, uint32)[0]",
               "runs": [{"file": r.name, "point": r.point, "sample": r.sample, "seed": r.seed,
                         "command": r.command(), **({"batch": where[r.name]} if r.name in where else {})}
                        for r in self.runs()]}
        if batches is not None:
            out["batches"] = [list(b) for b in batches]
            out["batch_dependent"] = bool(batch_dependent)
            out["batch_note"] = (
                "a run's result depends on the other runs of its batch (the elastic stage is fast-"
                "forwarded for the whole batch at once, elastic_speedup > 1): it is repeated exactly by "
                "simulate_batch() of its batch, in order; 'command' repeats its parameters alone"
                if batch_dependent else
                "each run's result is the one it gets alone: 'command' repeats it exactly")
        return out


# --------------------------------------------------------------- config file
#: the keys of a sweep config's ``[sweep]`` table: the options of ``taichi-shrink sweep``
#: that are not model parameters
SWEEP_TABLE_KEYS = ("samples", "base_seed", "batch", "workers", "scheduler", "scheduler_timeout",
                    "checkpoint_every", "out")


def load_sweep_config(path: str | Path) -> tuple[dict[str, Any], dict[str, list], dict[str, Any]]:
    """Read a sweep config (TOML).

    Keys are parameter names (``-`` or ``_``); a scalar value is a base value, an array
    (or a LIST string like ``"0:1:0.1"`` for a numeric parameter) is an axis. An optional
    table ``[sweep]`` holds the sweep's own options (:data:`SWEEP_TABLE_KEYS`: ``samples``,
    ``base_seed``, ``batch``, ``workers``, ``scheduler``, ``scheduler_timeout``,
    ``checkpoint_every``, ``out``).
    Returns (scalars, axes, sweep options).
    """
    p = Path(path)
    data = load_toml(p)
    sweep = data.pop("sweep", {})
    if not isinstance(sweep, dict):
        raise ParameterError(f"config file {str(p)!r}: 'sweep' must be a table ([sweep])")
    sweep = {k.replace("-", "_"): v for k, v in sweep.items()}
    allowed = SWEEP_TABLE_KEYS
    bad = sorted(set(sweep) - set(allowed))
    if bad:
        raise ParameterError(f"config file {str(p)!r}: unknown key{'s' if len(bad) > 1 else ''} "
                             f"{', '.join(map(repr, bad))} in [sweep]; allowed: {', '.join(allowed)}")
    unknown = sorted(set(data) - set(_FIELDS))
    if unknown:
        raise ParameterError(f"config file {str(p)!r}: unknown key{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(map(repr, unknown))}; known parameters: {', '.join(_FIELDS)}")
    scalars, axes = {}, {}
    for k, v in data.items():
        where = f"key {k!r} of config file {str(p)!r}"
        if isinstance(v, dict):
            raise ParameterError(f"config file {str(p)!r}: key {k!r} is a table; parameters are plain keys")
        if isinstance(v, list):
            axes[k] = parse_list(k, v, option=where)
        elif isinstance(v, str) and _type_of(k) in ("int", "float"):
            vals = parse_list(k, v, option=where)
            if len(vals) == 1:
                scalars[k] = vals[0]
            else:
                axes[k] = vals
        else:
            scalars[k] = v
    return scalars, axes, sweep


# ------------------------------------------------------------------ folders
def read_manifest(directory: str | Path) -> dict[str, Any] | None:
    """The manifest of a sweep folder, or None if there is none."""
    m = Path(directory) / MANIFEST
    if not m.exists():
        return None
    try:
        data = json.loads(m.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputFileError(f"sweep manifest {str(m)!r} cannot be read: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT or "definition" not in data:
        raise InputFileError(f"{str(m)!r} is not a taichi-shrink sweep manifest")
    if data.get("format_version", 0) > MANIFEST_VERSION:
        raise InputFileError(f"sweep manifest {str(m)!r} has format version {data.get('format_version')}; "
                             f"this taichi-shrink reads up to {MANIFEST_VERSION}")
    return data


def check_directory(spec: SweepSpec, directory: str | Path) -> dict[str, Any] | None:
    """Check that ``directory`` can hold ``spec`` without writing anything.

    Returns the existing manifest (same definition: a resume) or None (a new sweep).
    Raises :class:`OutputPathError` if the folder cannot be written or holds another
    sweep (naming what differs), or run files without a manifest.
    """
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise OutputPathError(f"option '--out' = {str(d)!r} is a file; give a folder for the sweep's run files")
    if not d.exists():
        parent = d.parent if str(d.parent) else Path(".")
        anc = parent
        while not anc.exists():
            anc = anc.parent
        if not anc.is_dir() or not os.access(anc, os.W_OK):
            raise OutputPathError(f"option '--out' = {str(d)!r} cannot be created: no write permission in {str(anc)!r}")
        return None
    if not os.access(d, os.W_OK):
        raise OutputPathError(f"option '--out' = {str(d)!r} cannot be written: no write permission")
    manifest = read_manifest(d)
    if manifest is None:
        h5 = sorted(x.name for x in d.glob("*.h5"))
        if h5:
            raise OutputPathError(
                f"option '--out' = {str(d)!r} holds {len(h5)} run file{'s' if len(h5) > 1 else ''} "
                f"({h5[0]}{', ...' if len(h5) > 1 else ''}) but no sweep manifest {MANIFEST}; give an empty "
                f"or new folder")
        return None
    diffs = spec.differences(manifest["definition"])
    if diffs:
        raise OutputPathError(
            f"option '--out' = {str(d)!r} holds another sweep (see {MANIFEST}); it differs in: "
            + "; ".join(diffs) + ". Give another folder, or repeat that sweep's own command to resume it")
    return manifest


def write_manifest(spec: SweepSpec, directory: str | Path, batches: Sequence[Sequence[str]] | None = None,
                   batch_dependent: bool = False) -> Path:
    """Write the manifest atomically (temporary file + rename); creates the folder."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"option '--out' = {str(d)!r} cannot be created: {exc.strerror or exc}") from None
    target = d / MANIFEST
    with atomic_write(target) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(spec.manifest(batches, batch_dependent), fh, indent=1, sort_keys=False)
            fh.write("\n")
    return target
