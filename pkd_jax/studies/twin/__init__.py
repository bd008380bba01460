"""The twin MTM study: the same measurements on real and simulated arms, the twin's constants
derived from the real arms' training grids and validation splits (:mod:`.calibration`), and the
real-arm protocol replayed on a simulated arm and compared with a real arm's own test-split
figures (:mod:`.replay`); the study that runs them (:mod:`.study`, ``TwinConfig`` and ``run``)
and its report (:mod:`.results`).
Script: ``sweeps/twin.py``; reference: ``docs/twin.md``."""
