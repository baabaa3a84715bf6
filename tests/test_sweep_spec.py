"""Sweep definitions without running anything: LISTs, seeds, names, manifests, config files."""

from __future__ import annotations

import json

import pytest

from taichi_shrink import Params
from taichi_shrink.errors import OutputPathError, ParameterError
from taichi_shrink.sweep import (MANIFEST, SweepSpec, check_directory, format_value, load_sweep_config,
                                 parse_list, read_manifest, run_name, run_seed, write_manifest)


@pytest.mark.parametrize("text, values", [
    ("0,0.3,0.65", [0.0, 0.3, 0.65]),
    (" 0.5 ", [0.5]),
    ("0:1:0.1", [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]),
    ("0:1:0.05", [round(0.05 * k, 12) for k in range(21)]),
    ("0:0.95:0.1", [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]),
    ("1:0:-0.5", [1.0, 0.5, 0.0]),
])
def test_parse_list_float(text, values):
    assert parse_list("delta", text) == values


def test_parse_list_exact_grid_values():
    # rounding makes 0:1:0.1 give the same floats as typing them
    assert parse_list("delta", "0:1:0.1")[3] == 0.3
    assert parse_list("delta", "0:1:0.05")[-1] == 1.0


def test_parse_list_other_types():
    assert parse_list("L", "10:40:10") == [10, 20, 30, 40]
    assert parse_list("L", "6,8") == [6, 8]
    assert parse_list("contacts", "true,false") == [True, False]
    assert parse_list("integrator", "gear5,verlet") == ["gear5", "verlet"]
    assert parse_list("delta", [0, 0.5, 1]) == [0.0, 0.5, 1.0]       # a TOML array


@pytest.mark.parametrize("name, text, words", [
    ("delta", "0,,1", ["--delta", "empty item"]),
    ("delta", "0:1", ["--delta", "start:stop:step"]),
    ("delta", "0:1:0", ["--delta", "step must not be 0"]),
    ("delta", "1:0:0.1", ["--delta", "other sign"]),
    ("delta", "a,b", ["--delta", "'a'", "number"]),
    ("delta", "", ["--delta", "empty"]),
    ("delta", "0.1,0.1", ["--delta", "twice"]),
    ("L", "6.5", ["--L", "integer"]),
    ("strain_rate", "1,nan", ["--strain-rate", "finite"]),
    ("contacts", "maybe", ["--contacts", "true or false"]),
])
def test_parse_list_malformed(name, text, words):
    with pytest.raises(ParameterError) as e:
        parse_list(name, text)
    for w in words:
        assert w in str(e.value)


def _spec(**kw):
    base = dict(L=6, until=0.03, threads=1)
    axes = kw.pop("axes", {"delta": [0.0, 0.5, 1.0]})
    return SweepSpec.make(Params(**base), axes, kw.pop("samples", 3), kw.pop("base_seed", 0))


def test_runs_names_and_seeds():
    spec = _spec(axes={"delta": [0.0, 0.5, 1.0], "a": [0.2, 0.8]})
    runs = spec.runs()
    assert len(runs) == 3 * 2 * 3
    assert runs[0].name == "delta=0.000_a=0.200_s000.h5"
    assert runs[-1].name == "delta=1.000_a=0.800_s002.h5"
    assert len({r.name for r in runs}) == len(runs)
    assert len({r.seed for r in runs}) == len(runs)
    for r in runs:
        assert r.params.seed == r.seed and r.params.delta == r.point["delta"] and r.params.a == r.point["a"]
        assert r.params.L == 6 and r.params.until == 0.03
    # a seed depends on the base seed, the point's values and the sample only
    again = SweepSpec.make(Params(L=6, until=0.03), {"a": [0.8, 0.2], "delta": [1.0, 0.0, 0.5]}, 3, 0)
    assert {r.name: r.seed for r in again.runs()} == {r.name: r.seed for r in runs}
    assert _spec(base_seed=1).runs()[0].seed != _spec().runs()[0].seed
    assert run_seed(0, {"delta": 0.5}, 2) == run_seed(0, {"delta": 0.5}, 2)


def test_command_repeats_a_run():
    r = _spec().runs()[4]
    cmd = r.command()
    assert cmd.startswith("taichi-shrink run ")
    assert f"--seed {r.seed}" in cmd and "--delta 0.5" in cmd and "--L 6" in cmd and "--until 0.03" in cmd
    assert "--threads" not in cmd


def test_names_of_values():
    assert format_value(0.3) == "0.300" and format_value(0.125) == "0.125" and format_value(0.0375) == "0.0375"
    assert format_value(1e9) == "1e+09" and format_value(40) == "40" and format_value(True) == "true"
    assert run_name({"delta": 0.3, "a": 0.8}, 3, 40) == "delta=0.300_a=0.800_s003.h5"
    assert run_name({"delta": 0.3}, 3, 2000) == "delta=0.300_s0003.h5"


@pytest.mark.parametrize("axes, samples, words", [
    ({"delta": [0.0, 1.5]}, 3, ["'delta'", "1.5", "0 <= delta <= 1"]),
    ({"delta": [0.0]}, 0, ["--samples", "0", ">= 1"]),
    ({"seed": [1, 2]}, 3, ["--seed", "cannot be swept", "--base-seed"]),
    ({"threads": [1, 2]}, 3, ["--threads", "runtime"]),
    ({"nonsense": [1]}, 3, ["unknown parameter", "nonsense"]),
])
def test_bad_definitions(axes, samples, words):
    with pytest.raises(ParameterError) as e:
        SweepSpec.make(Params(L=6), axes, samples)
    for w in words:
        assert w in str(e.value)


def test_manifest_roundtrip_and_refusal(tmp_path):
    spec = _spec()
    d = tmp_path / "sweep"
    assert check_directory(spec, d) is None and not d.exists()      # checks create nothing
    write_manifest(spec, d)
    man = read_manifest(d)
    assert man["definition"] == json.loads(json.dumps(spec.definition()))
    assert [r["file"] for r in man["runs"]] == [r.name for r in spec.runs()]
    assert check_directory(spec, d)["definition"] == man["definition"]   # same sweep: a resume
    assert SweepSpec.from_definition(man["definition"]).runs()[5].seed == spec.runs()[5].seed
    before = (d / MANIFEST).read_bytes()
    other = _spec(axes={"delta": [0.0, 0.5]}, samples=4)
    with pytest.raises(OutputPathError) as e:
        check_directory(other, d)
    msg = str(e.value)
    assert "holds another sweep" in msg and "--delta 0.0,0.5 here, 0.0,0.5,1.0 there" in msg
    assert "--samples 4 here, 3 there" in msg
    with pytest.raises(OutputPathError, match="--until 0.05 here, 0.03 there"):
        check_directory(SweepSpec.make(Params(L=6), {"delta": [0.0, 0.5, 1.0]}, 3), d)
    assert (d / MANIFEST).read_bytes() == before and sorted(p.name for p in d.iterdir()) == [MANIFEST]


def test_folder_with_run_files_but_no_manifest_is_refused(tmp_path):
    (tmp_path / "x.h5").write_bytes(b"")
    with pytest.raises(OutputPathError, match="no sweep manifest"):
        check_directory(_spec(), tmp_path)
    f = tmp_path / "afile"
    f.write_text("")
    with pytest.raises(OutputPathError, match="is a file"):
        check_directory(_spec(), f)


def test_config_file(tmp_path):
    cfg = tmp_path / "s.toml"
    cfg.write_text('L = 40\nuntil = 0.05\ndelta = "0:1:0.5"\na = [0.5, 0.8]\n'
                   '[sweep]\nsamples = 40\nbase_seed = 2\nbatch = 4\n')
    scalars, axes, opts = load_sweep_config(cfg)
    assert scalars == {"L": 40, "until": 0.05}
    assert axes == {"delta": [0.0, 0.5, 1.0], "a": [0.5, 0.8]}
    assert opts == {"samples": 40, "base_seed": 2, "batch": 4}
    cfg.write_text("L = 40\n[sweep]\nsampels = 4\n")
    with pytest.raises(ParameterError, match="sampels"):
        load_sweep_config(cfg)
    cfg.write_text("Lsize = 40\n")
    with pytest.raises(ParameterError, match="Lsize"):
        load_sweep_config(cfg)


@pytest.mark.parametrize("name, L, n_delta, samples, dt", [("reduced", 40, 11, 30, 2e-6),
                                                         ("paper", 80, 21, 200, 4e-6)])
def test_render_recipes(name, L, n_delta, samples, dt):
    from pathlib import Path
    render = Path(__file__).resolve().parents[1] / "render"
    scalars, axes, opts = load_sweep_config(render / f"{name}.toml")
    spec = SweepSpec.make(Params(**scalars), axes, opts["samples"], opts["base_seed"])
    assert spec.base.L == L and spec.samples == samples and spec.base.dt == dt
    assert spec.axes == (("delta", tuple(round(k / (n_delta - 1), 12) for k in range(n_delta))),)
    assert len(spec.runs()) == n_delta * samples
    assert (render / f"{name}.sh").stat().st_mode & 0o111
    assert f"run_recipe.sh\" {name}" in (render / f"{name}.sh").read_text()
