"""Calibrate the simulated MTMs against the real arms, and replay the real-arm protocol on them.

    python sweeps/twin.py --data ../shared/data/dfnn4gcc --out OUT [--quick] [--seeds N]
    python sweeps/twin.py --data ../shared/data/dfnn4gcc --out OUT --leave-out MTML_34863 \\
        [--real-results MTML_34863=results/real/MTML_34863/results.json]

1. every real arm of DATA (``<ARM>_<SN>/real/``, or the ones named by ``--arm``): per joint the
   RMS of tau, the RMS of the direction part d on the paired configurations of ``uniform/N4``,
   the per-visit std, and the outside-the-basis RRMSE of the least-squares MLSE4POL fit and of the
   arm's dVRK json PTM where it has one, on the validation split (what the derivation reads)
   and on the test splits (reported only; :mod:`pkd_jax.studies.twin.calibration`);
2. the twin's constants derived from the arms' training grids and validation splits
   (:func:`pkd_jax.studies.twin.calibration.derive_twin`; the outside-the-basis target per
   ``--basis-target``: ``best`` = per joint the lower of the two fits' validation RRMSE,
   ``grid`` = the least-squares fit alone) -> ``OUT/twin.json`` (the
   packaged ``pkd_jax/arms/models/twin.json`` is a copy of the default run's). With
   ``--leave-out ARM`` the derivation does not see ARM's recordings at all (its grid pattern
   included: the pattern arm is the first other MTML);
3. every simulated arm (``--sim``; default ideal and twin, with ``--leave-out`` the twin only):
   the same measurements on the real protocol's data (the grid with the directions of
   ``--pattern-arm``'s file, 160 validation and 400 test samples), and the real-arm protocol
   replayed (:func:`pkd_jax.studies.twin.replay.replay`). The twin is the packaged twin.json,
   with ``--leave-out`` this run's OUT/twin.json;
4. the twin's replay against real arms' own figures on their test splits
   (:func:`pkd_jax.studies.twin.replay.compare`): the json PTM and the least-squares PTM measured
   here from the recordings; LfS / PKD from ``--real-results ARM=FILE`` (a results.json of
   ``sweeps/real_arm.py --arm-dir ARM``), reported absent without it. With ``--leave-out ARM``
   the comparison is with ARM alone and is a prediction; without, with every arm, in-sample
   (the twin's constants were fitted on those arms' validation splits, random splits of the
   same recordings as their test splits);
5. ``OUT/calibration.json`` (``roles``: which numbers are fitted, which predicted),
   ``OUT/calibration.csv`` (the commit in its first line), ``OUT/calibration_d_ratio.png``,
   ``OUT/calibration_beyond_basis.png``, ``OUT/table.txt``.

The study from Python: ``pkd_jax.studies.twin.study.run(TwinConfig.quick(data=DATA), OUT)``.
Every run measures and derives anew (no cells, no ``--recompute``).
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.twin.study import TwinConfig, run


def main(argv=None) -> dict:
    return study_main(TwinConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
