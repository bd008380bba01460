"""The real-arm study at rest: every learner row scored as the controller commands a released arm
(eq. 23 with xi = 0: tau_c = (tau+ + tau-) / 2 clamped to the safe limits), from the members'
stored parameters, and the selection score that joins it to the direction score."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.metrics import rrmse
from pkd_jax.deploy.settings import make_settings
from pkd_jax.experiment.results import deployed_score
from pkd_jax.experiment.store import members_path
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies import real_arm
from pkd_jax.teacher.mlse4pol import ptm_both
from synthetic_arm import write_arm


def test_at_rest_is_the_clamped_mean_of_the_two_directions():
    s = make_settings([0.01] * 3, [0.1] * 3, [0.8] * 3, [-1.0, -1.0, -0.5], [1.0, 1.0, 0.5])
    pos = np.asarray([[0.4, 3.0, 0.9], [-0.2, -4.0, 0.1]])
    neg = np.asarray([[0.2, 1.0, 0.5], [-0.6, 0.0, -0.3]])
    np.testing.assert_allclose(real_arm.at_rest(pos, neg, s), [[0.3, 1.0, 0.5], [-0.4, -1.0, -0.1]], atol=1e-7)


def test_deployed_score_is_the_mean_of_the_two():
    assert deployed_score(30.0, 40.0) == 35.0
    assert deployed_score(25.5, 40.3) == 32.9


@pytest.mark.slow
def test_rest_rows_from_the_stored_members(tmp_path):
    arm = load_arm_dir(write_arm(tmp_path / "data"))
    rc = real_arm.RealConfig(seeds=2, T_p=200, max_epochs=4, ablation=False, beyond=True, chunk=None,
                             learners=("LfS", "PKD", "residual", "PKD-gravity"), draws=200)
    st = real_arm.prepare(arm, rc)
    cells = real_arm.study_cells(st)
    done = {c.key: real_arm.train_cell(st, c.learner, c.spec, tmp_path) for c in cells}
    res = real_arm.assemble(st, cells, done, out=tmp_path)
    both = real_arm.both_directions(st, cells, tmp_path)
    # both directions of the stored parameters give the stored predictions in the pose's direction
    for c in cells:
        stored = real_arm.member_predictions(members_path(tmp_path, c.key))["N400"]
        pos, neg = both[c.key]["N400"]
        u = np.asarray(st.tests["N400"].u)
        np.testing.assert_allclose(np.where(u > 0.5, pos, neg), stored, atol=2e-5)
    settings, _ = real_arm.controller_settings(st)
    s = st.tests["N400"]
    pos, neg = ptm_both(st.theta, jnp.asarray(s.q))
    tc = np.clip((np.asarray(pos) + np.asarray(neg)) / 2, settings.tau_lower, settings.tau_upper)
    ptm_rest = 100 * np.asarray(rrmse(jnp.asarray(tc, jnp.float32), s.tau, s.mask))
    np.testing.assert_allclose(res["rrmse_rest"]["N400"]["PTM"]["per_joint_mean"], ptm_rest, atol=2e-3)
    for k in st.tests:
        assert set(res["rrmse_rest"][k]) == set(res["rrmse"][k])
        assert res["rrmse_rest"][k]["selected"] == res["rrmse_rest"][k][res["selection"]["chosen"]]
    # an ensemble at rest: its members' mean tau+- through one clamp
    c = next(c for c in cells if c.key == "PKD")
    pos, neg = both["PKD"]["N40"]
    pick = np.argmin(np.asarray(done["PKD"]["valid_rrmse_runs"]), -1)
    mean = [a[np.arange(2), pick].mean(0) for a in (pos, neg)]
    ens = 100 * np.asarray(rrmse(jnp.asarray(real_arm.at_rest(*mean, settings)), st.tests["N40"].tau,
                                 st.tests["N40"].mask))
    np.testing.assert_allclose(res["rrmse_rest"]["N40"]["ensemble"]["per_joint_mean"], ens, atol=2e-3)
    sel = res["selection"]
    for m, v in sel["scores"].items():
        assert v == deployed_score(sel["scores_direction"][m], sel["scores_rest"][m])
    assert "PKD-gravity-ensemble" in sel["scores"] and sel["select_avg_rrmse"] == min(sel["scores"].values())
    iv = res["intervals_rest"]["N400"]
    assert "PKD - PTM" in iv["differences"] and "PTM" in iv["rows"]
    assert iv["rows"]["PTM"]["value"] == pytest.approx(res["rrmse_rest"]["N400"]["PTM"]["avg_mean"], abs=0.05)
