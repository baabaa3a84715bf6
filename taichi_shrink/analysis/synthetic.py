"""Run files made without the simulator: for tests, benchmarks and trying the analysis.

:func:`make_run` wraps a hand-built graph (masses, boundary flags, beams, break strains)
into a :class:`~taichi_shrink.runfile.RunData` that :func:`~taichi_shrink.runfile.write_run`
can store and :func:`~taichi_shrink.runfile.read_run` reads back. :func:`synthetic_run`
puts a synthetic breaking sequence on a real random Voronoi lattice (MODEL §1, §4): each
beam breaks at its own threshold ε_th (uniform on ε̄_th (1 ± δ)) divided by a random load
factor, rounded up to a multiple of ``strain_step`` (so that, as in a real run, several
beams break in the same step). The breaking *order* is random, not mechanical: the
result has the layout and the statistics of a run file, not its physics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..lattice import build_lattice, draw_thresholds, voronoi_lattice
from ..params import Params
from ..runfile import RunData

__all__ = ["make_run", "synthetic_run", "square_lattice_run"]


def make_run(mass, boundary, beam_i, beam_j, broken_at, *, params: dict[str, Any] | None = None,
             final_strain: float | None = None, lattice: dict[str, np.ndarray] | None = None,
             path: str | None = None) -> RunData:
    """A RunData holding a hand-built network.

    Parameters
    ----------
    mass : (N,) polygon masses [g]
    boundary : (N,) bool, fixed boundary polygons
    beam_i, beam_j : (B,) int, the two polygons of each beam
    broken_at : (B,) strain at which each beam broke, NaN for intact
    params : run parameters (default: ``Params()`` of the package with ``L`` from N)
    final_strain : last strain of the run (default: ``params['until']``)
    lattice : optional real lattice datasets (seeds, centroid, verts …) to store as well
    """
    mass = np.asarray(mass, dtype=float)
    n = len(mass)
    broken_at = np.asarray(broken_at, dtype=float)
    if params is None:
        params = Params(L=max(3, int(round(np.sqrt(n))))).to_dict(physical_only=True)
    params = dict(params)
    final = float(params.get("until", 0.05) if final_strain is None else final_strain)
    rho = float(params.get("rho", 5.0))
    lat = {"seeds": np.zeros((n, 2)), "centroid": np.zeros((n, 2)), "area": mass / rho,
           "mass": mass, "boundary": np.asarray(boundary, dtype=bool),
           "vert_offset": np.zeros(n + 1, dtype=np.int64), "verts": np.zeros((0, 2))}
    if lattice:
        lat.update({k: np.asarray(v) for k, v in lattice.items()})
    lat["mass"], lat["boundary"] = mass, np.asarray(boundary, dtype=bool)
    fin = np.isfinite(broken_at)
    hs = np.linspace(0.0, final, 11)
    broken_count = np.array([np.count_nonzero(broken_at[fin] <= s) for s in hs], dtype=np.int64)
    nb = max(len(broken_at), 1)
    step = np.where(fin, np.rint(np.nan_to_num(broken_at) / 1e-6), -1).astype(np.int64)
    beams = {"i": np.asarray(beam_i, dtype=np.int32), "j": np.asarray(beam_j, dtype=np.int32),
             "broken_at": broken_at, "broken_step": step}
    history = {"step": np.rint(hs / 1e-6).astype(np.int64), "time": hs, "strain": hs,
               "broken": broken_count, "broken_fraction": broken_count / nb,
               "kinetic_energy": np.zeros_like(hs)}
    return RunData(params=params, lattice=lat, beams=beams, history=history,
                   attrs={"final_strain": final, "arch": "synthetic", "synthetic": True}, path=path)


def synthetic_run(L: int = 30, seed: int = 0, delta: float = 0.5, *, a: float = 0.8,
                  until: float = 0.05, eps_th: float = 0.03, load_spread: float = 0.4,
                  strain_step: float = 2e-5, **params: Any) -> RunData:
    """A run file's content with a synthetic breaking sequence on a real random lattice.

    Beam b breaks at ceil(ε_th,b / f_b / strain_step) · strain_step, with f_b uniform on
    [1 − load_spread, 1 + load_spread] (drawn from ``seed``), if that is ≤ ``until``;
    else it stays intact (NaN). Thresholds come from the package's own
    :func:`~taichi_shrink.lattice.draw_thresholds`, so ε_k ≈ ε̄_th (1 − δ)/(1 + spread).
    """
    p = Params(L=L, seed=seed, delta=delta, a=a, until=until, eps_th=eps_th, **params)
    lat = build_lattice(p)
    eps, _theta = draw_thresholds(lat.n_beams, p)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7919]))
    f = 1.0 + load_spread * (2.0 * rng.random(lat.n_beams) - 1.0)
    at = np.ceil(eps / f / strain_step) * strain_step
    at = np.where(at <= until, at, np.nan)
    pd = p.to_dict(physical_only=True)
    pd["taichi_shrink_version"] = "synthetic"
    lattice = {"seeds": lat.seeds, "centroid": lat.polygon_centroid, "area": lat.polygon_area,
               "radius": lat.polygon_radius, "vert_offset": lat.polygon_vert_offset,
               "verts": lat.polygon_verts}
    return make_run(lat.polygon_area * p.rho, lat.polygon_boundary, lat.beam_i, lat.beam_j, at,
                    params=pd, final_strain=until, lattice=lattice)


def square_lattice_run(L: int, broken: dict[tuple[int, int], float] | None = None, *,
                       mass=None, final_strain: float = 0.05, **params: Any) -> RunData:
    """The regular L x L square lattice (a = 0: seeds at the plaquette centres, polygon
    k = iy * L + ix, beams between the 4 nearest neighbours only) with the beams named in
    ``broken`` ({(i, j): strain}, either order) broken at those strains.

    ``mass`` overrides the polygon masses (default ρ · 1 cm², ρ = 5 g/cm³).
    """
    iy, ix = np.divmod(np.arange(L * L), L)
    lat = voronoi_lattice(np.stack([ix + 0.5, iy + 0.5], axis=1), L)
    index = {(int(a), int(b)): n for n, (a, b) in enumerate(zip(lat.beam_i, lat.beam_j))}
    at = np.full(lat.n_beams, np.nan)
    for (a, b), s in (broken or {}).items():
        key = (min(a, b), max(a, b))
        if key not in index:
            raise KeyError(f"polygons {a} and {b} share no beam on the {L}x{L} square lattice")
        at[index[key]] = s
    p = Params(L=max(L, 3), a=0.0, until=final_strain, **params).to_dict(physical_only=True)
    p["L"] = L
    m = lat.polygon_area * p["rho"] if mass is None else np.asarray(mass, dtype=float)
    lattice = {"seeds": lat.seeds, "centroid": lat.polygon_centroid, "area": lat.polygon_area,
               "vert_offset": lat.polygon_vert_offset, "verts": lat.polygon_verts}
    return make_run(m, lat.polygon_boundary, lat.beam_i, lat.beam_j, at, params=p,
                    final_strain=final_strain, lattice=lattice)
