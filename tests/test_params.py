"""Parameters: Table I defaults, TOML loading, validation with messages a person can act on."""

import math

import pytest

from taichi_shrink import ParameterError, Params, load_params


def test_table_one_defaults():
    p = Params()
    assert (p.L, p.a, p.rho, p.Y, p.E, p.D_s) == (80, 0.8, 5.0, 1e9, 1e9, 5e8)
    assert (p.eps_th, p.theta_th, p.delta) == (0.03, 3.0, 0.0)
    assert p.G == p.E / 2  # MODEL §2 correction: b = 2 / D_b  ->  G = E / 2
    assert math.isclose(p.theta_th_rad, math.radians(3.0))
    assert p.integrator == "gear5" and p.precision == "f64" and p.tension_only


def test_toml_then_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('L = 12\ndelta = 0.4\nstrain-rate = 0.5\nintegrator = "verlet"\n')
    p = load_params(f)
    assert (p.L, p.delta, p.strain_rate, p.integrator) == (12, 0.4, 0.5, "verlet")
    q = load_params(f, delta=0.7, L=None)
    assert (q.L, q.delta) == (12, 0.7)


@pytest.mark.parametrize("kw, words", [
    ({"delta": 1.5}, ["'delta'", "1.5", "0 <= delta <= 1"]),
    ({"delta": -0.1}, ["'delta'", "-0.1"]),
    ({"a": 1.2}, ["'a'", "1.2", "0 <= a <= 1"]),
    ({"L": 2}, ["'L'", "2", "3 <= L"]),
    ({"L": -5}, ["'L'", "-5"]),
    ({"E": -1.0}, ["'E'", "0 < E"]),
    ({"E": 0.0}, ["'E'", "0 < E"]),
    ({"dt": 0.0}, ["'dt'", "0 < dt"]),
    ({"L": 3.5}, ["'L'", "integer"]),
    ({"delta": "big"}, ["'delta'", "number"]),
    ({"tension_only": 1}, ["'tension_only'", "true or false"]),
    ({"integrator": "rk4"}, ["'integrator'", "gear5", "verlet"]),
    ({"E": float("nan")}, ["'E'", "finite"]),
])
def test_invalid_values_name_parameter_value_and_range(kw, words):
    with pytest.raises(ParameterError) as exc:
        Params(**kw)
    msg = str(exc.value)
    for w in words:
        assert w in msg, msg
    assert "\n" not in msg


def test_unknown_keys_listed(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("L = 10\nshear = 3\n")
    with pytest.raises(ParameterError) as exc:
        load_params(f)
    assert "'shear'" in str(exc.value) and "known parameters" in str(exc.value) and "delta" in str(exc.value)
    with pytest.raises(ParameterError, match="'bogus'"):
        load_params(None, bogus=1)


def test_bad_toml_files(tmp_path):
    with pytest.raises(ParameterError, match="cannot be read"):
        load_params(tmp_path / "missing.toml")
    f = tmp_path / "bad.toml"
    f.write_text("L = = 3")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_params(f)


def test_json_is_canonical_and_physical():
    p = Params(delta=0.3, seed=7, threads=1)
    q = Params(delta=0.3, seed=7, threads=2)
    assert p.to_json() == q.to_json()  # threads do not change results
    assert '"delta": 0.3' in p.to_json() and '"seed": 7' in p.to_json()
