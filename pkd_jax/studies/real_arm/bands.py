"""The uncertainty of the members' spread as a band, scaled on the selection rows and compared
with constant bands on every test split (:mod:`pkd_jax.experiment.uncertainty`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.experiment.plots import band_along
from pkd_jax.experiment.uncertainty import band, calibration_report, compare_bands, ensemble_spread, min_rows
from pkd_jax.studies.real_arm.cells import SELECT, Cell, row_predictions, row_source
from pkd_jax.studies.real_arm.sources import RealStudy
from pkd_jax.teacher.mlse4pol import ptm_predict

UNCERTAINTY_ROW = "PKD-val"
"""The members whose spread is the per-pose uncertainty: every seed's validation-chosen PKD
(the ``ensemble`` row is their mean)."""


BAND_ROW = "ensemble"
"""The row whose exported file carries the calibrated band: the mean of the :data:`UNCERTAINTY_ROW`
members, the same runs."""


def uncertainty(st: RealStudy, cells: list[Cell], done: dict, out: Path, level: float = 0.9) -> dict | None:
    """Per-pose uncertainty of the ``ensemble`` row (:mod:`pkd_jax.experiment.uncertainty`): the
    members' spread and their gap to the teacher, scaled on the selection rows so that the
    nominal band covers ``level`` there (``scale``, per joint); coverage and sharpness on every
    test split, and per test split the band along its rows (``out/band_<split>.png``,
    :func:`pkd_jax.experiment.plots.band_along`)."""
    if row_source(st, cells, UNCERTAINTY_ROW) is None:
        return None
    if st.select.per_joint:
        return {"members": UNCERTAINTY_ROW, "level": level, "splits": {},
                "note": "the selection rows know one joint's direction each: a band per joint is not scaled on them"}
    n_sel = int(np.asarray(st.select.mask).sum())
    if n_sel < min_rows(level):
        return {"members": UNCERTAINTY_ROW, "level": level, "splits": {},
                "note": f"{n_sel} selection rows: too few to scale a {100 * level:.0f} % band"}
    pr = lambda k: row_predictions(st, cells, done, out, UNCERTAINTY_ROW, k)  # noqa: E731
    ptm = lambda s: np.asarray(ptm_predict(st.theta, s.q, s.u, st.psi))  # noqa: E731
    sel_pred, sel_ptm = pr(SELECT), ptm(st.select)
    res = {}
    for k, s in st.tests.items():
        keep = np.asarray(s.mask) > 0
        if not keep.any():
            continue
        pred, teacher, tau = pr(k), ptm(s), np.asarray(s.tau)
        res[k] = calibration_report(sel_pred, np.asarray(st.select.tau), pred, tau, sel_ptm, teacher, level=level,
                                    mask_sel=np.asarray(st.select.mask), mask_test=np.asarray(s.mask))
        res[k]["against_constant_bands"] = compare_bands(sel_pred, np.asarray(st.select.tau), pred, tau, sel_ptm,
                                                         teacher, level=level, mask_sel=np.asarray(st.select.mask),
                                                         mask_test=np.asarray(s.mask), draws=st.rc.draws)
        mean, spread = ensemble_spread(pred[:, keep], teacher[keep])
        band_along(out / f"band_{k}.png", tau[keep], mean, *band(mean, spread, res[k]["scale"]),
                   f"{st.arm.name}, test {k}: the {UNCERTAINTY_ROW} members' {100 * level:.0f} % band "
                   f"(scaled on the selection rows)")
    u = {"members": UNCERTAINTY_ROW, "level": level, "splits": res}
    if res:   # the scale sees the selection rows only: the same for every test split
        u["scale"] = next(iter(res.values()))["scale"]
    return u
