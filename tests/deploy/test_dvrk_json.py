"""A model as a dVRK console gc json: the MLSE4POL fit of a model's torques and the json writer."""
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.sampling import make_limits, sample_q
from pkd_jax.deploy.dvrk_json import ORIGIN_FIELD, dvrk_json_name, fit_error, fit_mlse4pol, template_degrees, write_dvrk_json
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, ptm_both, ptm_predict

# MTML_34863's dataCollection_config_customized.json (degrees)
LIM = make_limits([-9, -14, -34, -190, -85, -40], [18, 9, 34, 80, 175, 40], (1, 2), -11, 9)
DEGREES = (4, 1, 4, 4, 4, 4)
N_FIT = 1000   # one pose count everywhere: the eager JAX ops compile once per shape


def synthetic_theta(seed=0, degrees=DEGREES) -> PTMParams:
    """A PTM with float32 parameters of MTM-like size, zeros above each joint's order."""
    r = np.random.default_rng(seed)
    cols = np.arange(5)[None, :] <= np.asarray(degrees)[:, None]
    f = lambda a: jnp.asarray(a, jnp.float32)
    return PTMParams(f(r.normal(0, 0.05, 10)), f(r.normal(0, 0.02, (6, 5)) * cols),
                     f(r.normal(0, 0.02, (6, 5)) * cols))


def _vec(g, t):
    return [0 if x == 0 else float(x) for x in np.concatenate([np.asarray(g), np.asarray(t).reshape(-1)])]


def synthetic_template(path, theta, indent=4, newline="\n"):
    """A gc json in the structure of the dVRK tool's, its numbers float32 values (so that writing
    the same theta back reproduces the lists' text)."""
    d = {"ARM_NAME": "MTML", "SN": "99999", "date_time": "January-01-2020-00:00:00",
         "lse": {"std_filter": 0.3, "g_constant": 9.81,
                 **{f"joint{j}": {"fit_method": f"{DEGREES[j - 1]}POL"} for j in range(6, 0, -1)}},
         "GC_controller": {"safe_upper_torque_limit": [0.06, 0.7, 0.6, 0.1, 0.04, 0.03, 0],
                           "db_vel_vec": [0.02, 0.02, 0.02, 0.01, 0.008, 0.008, 0.01],
                           "gc_dynamic_params_pos": _vec(theta.theta_g, theta.theta_pos),
                           "gc_dynamic_params_neg": _vec(theta.theta_g, theta.theta_neg),
                           "joint_position_lower_limit": [-7, -14, -34, -190, -85, -40, -400]},
         "version": "2.0",
         "GC_Test": {"ONLINE_GC_DRT": {"duration": 2, "rate": 100}}}
    text = json.dumps(d, indent=indent, separators=(",", ":") if indent is None else None)
    path.write_bytes((text.replace("\n", newline) + newline).encode())
    return path


def _key_paths(d, prefix=()):
    out = []
    for k, v in d.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out += _key_paths(v, prefix + (k,))
    return out


def _without_written(d):
    d = json.loads(json.dumps(d))
    for f in ("gc_dynamic_params_pos", "gc_dynamic_params_neg"):
        d["GC_controller"].pop(f)
    d.pop(ORIGIN_FIELD, None)
    return d


def _one_insertion(old: str, new: str) -> str:
    """The text inserted into ``old`` to give ``new`` (AssertionError if it is not one insertion)."""
    i = next((k for k, (a, b) in enumerate(zip(old, new)) if a != b), len(old))
    extra = len(new) - len(old)
    assert extra > 0 and new[i + extra:] == old[i:], "not a single insertion"
    return new[i:i + extra]


def _lists_blanked(text: str) -> str:
    return re.sub(r'("gc_dynamic_params_(?:pos|neg)"\s*:\s*)\[[^\]]*\]', r"\1[]", text)


def _assert_only_lists_and_origin_changed(old: str, new: str):
    """With the two lists blanked, the output is the template plus the origin field, byte for byte."""
    inserted = _one_insertion(_lists_blanked(old), _lists_blanked(new))
    assert ORIGIN_FIELD in json.loads("{" + inserted.lstrip(", \r\n") + "}")


def _assert_same_predictions(a: PTMParams, b: PTMParams, atol=0.0):
    q = sample_q(jax.random.PRNGKey(7), N_FIT, LIM)
    u = jax.random.bernoulli(jax.random.PRNGKey(8), 0.5, q.shape).astype(jnp.float32)
    np.testing.assert_allclose(ptm_predict(a, q, u), ptm_predict(b, q, u), rtol=0, atol=atol)


@pytest.mark.parametrize("indent,newline", [(None, "\n"), (4, "\n"), (2, "\r\n")])
def test_round_trip_keeps_every_byte_but_the_parameters(tmp_path, indent, newline):
    theta = synthetic_theta()
    tpl = synthetic_template(tmp_path / "tpl.json", theta, indent, newline)
    out = write_dvrk_json(theta, tpl, tmp_path / "gc-MTML-99999.json", {"model": "unit", "commit": "abc"})
    old, new = tpl.read_bytes().decode(), out.read_bytes().decode()
    # the same parameters written back: the template's bytes plus the origin field, nothing else
    inserted = _one_insertion(old, new)
    origin = json.loads("{" + inserted.lstrip(", \r\n") + "}")
    assert origin == {ORIGIN_FIELD: {"template": "tpl.json", "model": "unit", "commit": "abc"}}
    if indent is not None:
        assert inserted.startswith("," + newline + " " * indent + f'"{ORIGIN_FIELD}": {{' + newline)
    back = from_dvrk_json(out)
    for a, b in zip(back, theta):
        np.testing.assert_array_equal(a, b)
    # an exported json as the template of the next export: its origin is replaced, not repeated
    again = write_dvrk_json(theta, out, tmp_path / "again.json", {"model": "second"})
    text = again.read_bytes().decode()
    assert text.count(f'"{ORIGIN_FIELD}"') == 1
    assert json.loads(text)[ORIGIN_FIELD] == {"template": out.name, "model": "second"}
    assert _one_insertion(old, text).startswith(inserted[:inserted.index("{") + 1])


def test_round_trip_of_a_fitted_theta(tmp_path):
    """A fit's parameters written into the template read back exactly; every other field, key
    order and the version are the template's."""
    tpl = synthetic_template(tmp_path / "tpl.json", synthetic_theta(0))
    target = synthetic_theta(3)
    fit = fit_mlse4pol(lambda q: ptm_both(target, q), LIM, n_poses=N_FIT, degrees=DEGREES)
    out = write_dvrk_json(fit, tpl, tmp_path / "out.json", {"model": "unit"})
    _assert_same_predictions(from_dvrk_json(out), fit, atol=0.0)
    d_old, d_new = json.loads(tpl.read_text()), json.loads(out.read_text())
    assert _without_written(d_new) == _without_written(d_old)
    assert _key_paths(d_new) == _key_paths(d_old) + [(ORIGIN_FIELD,), (ORIGIN_FIELD, "template"),
                                                     (ORIGIN_FIELD, "model")]
    assert d_new["version"] == "2.0"
    # only the numbers inside the two lists changed, in the template's layout
    _assert_only_lists_and_origin_changed(tpl.read_text(), out.read_text())


def test_fit_recovers_a_ptm_and_updates_fit_methods(tmp_path):
    """Known value: the MLSE4POL fit of a PTM's own torques is that PTM (up to float32). With
    4th-order polynomials everywhere the template's 1POL joint becomes 4POL in the output."""
    target = synthetic_theta(1)
    both = lambda q: ptm_both(target, q)
    fit = fit_mlse4pol(both, LIM, n_poses=N_FIT)
    _assert_same_predictions(fit, target, atol=2e-5)
    err = fit_error(fit, both, LIM, n_poses=N_FIT)
    assert err["avg_rrmse_percent"] < 0.01 and len(err["rrmse_pos_percent"]) == 6
    assert fit_error(synthetic_theta(2), both, LIM, n_poses=N_FIT)["avg_rrmse_percent"] > 10
    tpl = synthetic_template(tmp_path / "tpl.json", synthetic_theta(0))
    assert template_degrees(tpl) == DEGREES
    d = json.loads(write_dvrk_json(fit, tpl, tmp_path / "out.json", {}).read_text())
    assert [d["lse"][f"joint{j}"]["fit_method"] for j in range(1, 7)] == ["4POL"] * 6


def test_real_json_round_trip_and_recovery(tmp_path, data_dir):
    real_json = data_dir / "MTML_34863" / "real" / "gc-MTML-34863.json"
    if not real_json.exists():
        pytest.skip(f"shared MTM json not found at {real_json}")
    ptm = from_dvrk_json(real_json)
    degrees = template_degrees(real_json)
    assert degrees == DEGREES
    fit = fit_mlse4pol(lambda q: ptm_both(ptm, q), LIM, n_poses=N_FIT, degrees=degrees)
    _assert_same_predictions(fit, ptm, atol=1e-4)   # torques up to ~0.5 N m
    out = write_dvrk_json(fit, real_json, tmp_path / dvrk_json_name("MTML_34863"),
                          {"model": "MTML_34863 PTM", "fitted_on_poses": N_FIT})
    _assert_same_predictions(from_dvrk_json(out), fit, atol=0.0)
    d_old, d_new = json.loads(real_json.read_text()), json.loads(out.read_text())
    assert _without_written(d_new) == _without_written(d_old)
    assert _key_paths(d_new) == _key_paths(d_old) + [(ORIGIN_FIELD,)] + [(ORIGIN_FIELD, k) for k in
                                                     ("template", "model", "fitted_on_poses")]
    _assert_only_lists_and_origin_changed(real_json.read_text(), out.read_text())


def test_dvrk_json_name():
    assert dvrk_json_name("MTML_34863") == "gc-MTML-34863.json"
    assert dvrk_json_name("PSM_2_123") == "gc-PSM_2-123.json"
    with pytest.raises(ValueError, match="MTML34863"):
        dvrk_json_name("MTML34863")


def test_template_and_theta_errors(tmp_path):
    theta = synthetic_theta()
    good = json.loads(synthetic_template(tmp_path / "good.json", theta).read_text())

    def write(name, d):
        p = tmp_path / name
        p.write_text(d if isinstance(d, str) else json.dumps(d))
        return p

    no_gc = write("no_gc.json", {k: v for k, v in good.items() if k != "GC_controller"})
    with pytest.raises(ValueError, match="no_gc.json.*missing field 'GC_controller'"):
        write_dvrk_json(theta, no_gc, tmp_path / "o.json", {})
    short = json.loads(json.dumps(good))
    short["GC_controller"]["gc_dynamic_params_neg"] = short["GC_controller"]["gc_dynamic_params_neg"][:39]
    with pytest.raises(ValueError, match="gc_dynamic_params_neg' must hold 40 numbers, has 39"):
        write_dvrk_json(theta, write("short.json", short), tmp_path / "o.json", {})
    missing = json.loads(json.dumps(good))
    del missing["GC_controller"]["gc_dynamic_params_pos"]
    with pytest.raises(ValueError, match="missing field 'GC_controller.gc_dynamic_params_pos'"):
        write_dvrk_json(theta, write("missing.json", missing), tmp_path / "o.json", {})
    with pytest.raises(ValueError, match="not valid JSON"):
        write_dvrk_json(theta, write("broken.json", '{"GC_controller": '), tmp_path / "o.json", {})
    tpl = tmp_path / "good.json"
    with pytest.raises(ValueError, match="theta_pos contains NaN"):
        write_dvrk_json(theta._replace(theta_pos=theta.theta_pos.at[2, 1].set(jnp.nan)), tpl, tmp_path / "o.json", {})
    with pytest.raises(ValueError, match=r"theta_neg has shape \(6, 3\)"):
        write_dvrk_json(theta._replace(theta_neg=theta.theta_neg[:, :3]), tpl, tmp_path / "o.json", {})
    with pytest.raises(ValueError, match="origin"):
        write_dvrk_json(theta, tpl, tmp_path / "o.json", {"rrmse": float("nan")})
    assert not (tmp_path / "o.json").exists()


def test_fit_errors():
    nan_model = lambda q: (jnp.full(q.shape, jnp.nan), jnp.zeros(q.shape))
    with pytest.raises(ValueError, match="NaN or inf in tau_pos at 1000 of 1000 poses"):
        fit_mlse4pol(nan_model, LIM, n_poses=N_FIT)
    with pytest.raises(ValueError, match=r"tau_neg of shape \(1000, 5\)"):
        fit_mlse4pol(lambda q: (q, q[:, :5]), LIM, n_poses=N_FIT)
    with pytest.raises(ValueError, match="6 joints, the limits have 3"):
        fit_mlse4pol(lambda q: (q, q), make_limits([-1] * 3, [1] * 3), n_poses=N_FIT)
    with pytest.raises(ValueError, match="degrees must be 6 integers"):
        fit_mlse4pol(lambda q: (q, q), LIM, n_poses=20, degrees=[4, 5, 4, 4, 4, 4])
