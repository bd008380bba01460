"""The real-arm study end to end: a Config's source -> prepare -> cells (resumable) -> assemble ->
export -> report.
"""
from __future__ import annotations

import time
from pathlib import Path

from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import (
    CellStore,
    cell_commits,
    members_path,
    provenance,
    run_cells,
    splits_digest,
)
from pkd_jax.recordings.dfnn4gcc import ArmData, load_arm_dir
from pkd_jax.recordings.dvrk_session import (
    DvrkSession,
    read_session,
)
from pkd_jax.studies.real_arm.assembly import assemble, report
from pkd_jax.studies.real_arm.cells import study_cells, train_cell
from pkd_jax.studies.real_arm.config import RealConfig
from pkd_jax.studies.real_arm.export import export_dvrk, export_selected
from pkd_jax.studies.real_arm.sources import prepare, prepare_session, recordings_arm, session_inputs, tool_reproduction


def run(cfg: RealConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here) on the data it names: its arm folder
    (``arm_dir``), recordings of any arm (``recordings``, :func:`recordings_arm` with ``mjcf``
    and ``limits_json``) or a dVRK tool session (``dvrk_session``, with ``arm_dir`` as the
    tests), then :func:`run_on`. ``argv``: the command line, for the provenance only.
    ``run(RealConfig.quick(arm_dir="../shared/data/dfnn4gcc/MTML_34863"), "results/real_quick")``.
    Returns the results dict (also ``out/results.json``)."""
    cfg = cfg.validate()
    if cfg.recordings is not None:
        arm, psi, record = recordings_arm(cfg.recordings, cfg.mjcf, cfg.limits_json)
        return run_on(arm, cfg, out, argv, recompute=recompute, psi=psi, arm_record=record)
    return run_on(cfg.arm_dir, cfg, out, argv, recompute=recompute, session=cfg.dvrk_session)


def run_on(arm: ArmData | str | Path | None, rc: RealConfig, out: str | Path, argv=None, recompute: bool = False,
            psi=None, arm_record: dict | None = None, session: DvrkSession | str | Path | None = None) -> dict:
    """The whole study on one arm (an :class:`ArmData` or its ``<ARM>_<SN>`` folder; the
    source fields of ``rc`` are not read): prepare -> cells (resumable, ``out/cells``; a cell of
    other data files is recomputed, ``recompute`` recomputes all) -> assemble -> report; with
    ``rc.export`` also the selected row's model. ``session``: train on a dVRK tool session
    instead (:func:`prepare_session`; ``arm``, if given, only tests). ``rc``'s settings are
    checked first (:meth:`RealConfig.validate` with the data in hand). Returns the results dict (also
    ``out/results.json``)."""
    t0 = time.time()
    rc = rc.validate(data_in_hand=True)
    out = Path(out)
    if arm is not None and not isinstance(arm, ArmData):
        arm = load_arm_dir(arm, require=() if session is not None else ("uniform/N4",))
    if session is not None:
        session = session if isinstance(session, DvrkSession) else read_session(session, tool_json=rc.tool_json)
        for note in session.notes:
            progress(note)
        st = prepare_session(session, arm, rc)
        arm = st.arm
    if arm is None:
        raise ValueError("real_arm.run_on: give an arm (folder or ArmData) or a dVRK session")
    if rc.export_dvrk_json and arm.gc_json is None:
        raise ValueError(f"{arm.name}: --export-dvrk-json needs the arm's gc-*.json as the template (none found)")
    inputs = {"data": splits_digest(arm.split_files)} if arm.split_files else {}
    if session is not None:   # which rows count (the dropped poses, the flags) and which json teaches
        inputs.update(session_inputs(st))
    store = CellStore(out, inputs)
    if session is None:
        st = prepare(arm, rc, psi)
    cells = study_cells(st)
    by_key = {c.key: c for c in cells}
    for c in cells:   # a cell that records no members digest is judged by its members file being there
        cell = store.read(c.key)
        if cell is not None and "members_digest" not in cell and not members_path(out, c.key).exists():
            store.path(c.key).unlink(missing_ok=True)
    done = run_cells(store, [(c.key, c.config) for c in cells],
                     lambda k: train_cell(st, by_key[k].learner, by_key[k].spec, out),
                     lambda k: f"{rc.seeds} seeds x {len(by_key[k].spec[2])} settings in one jitted call",
                     recompute=recompute)
    results = assemble(st, cells, done, out=out)
    results["cell_commits"] = cell_commits(done)
    if session is not None:
        results["tool_reproduction"] = tool_reproduction(session, st.tests)
    if arm_record:
        results["arm_record"] = arm_record
    if rc.export is not None:
        results["exported"] = str(export_selected(st, cells, done, out, results["selection"]["chosen"],
                                                  results["selection"], results.get("uncertainty")))
        if rc.export_dvrk_json:
            results["exported_dvrk_json"] = export_dvrk(st, Path(results["exported"]))
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = provenance(argv, inputs)
    report(results, out)
    progress(f"done in {time.time() - t0:.0f} s")
    return results
