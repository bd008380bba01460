"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4) on the packaged 7-DOF arm: a
thin alias of ``sweeps/data_efficiency.py --mjcf`` (issue 14).

    python sweeps/other_arm.py --out results/arm7 [--quick] [--beyond]
    # is
    python sweeps/data_efficiency.py --mjcf pkd_jax/arms/arm7.xml --disturbance file --facts arm7 \\
        --basis dh --out results/arm7 [--quick] [--beyond]

The packaged arm (``pkd_jax/arms/arm7.xml``, a KUKA-iiwa-like serial arm with its own springs
and two stiff cables; ``docs/other-arm.md``), nothing downloaded at run time: ``--disturbance
file`` keeps exactly the file's springs and cables, ``--facts arm7`` brings its joints, limits,
friction and noise levels, ``--basis dh`` its teacher's gravity basis (the potential regressor of
its DH table, :func:`pkd_jax.teacher.dh_basis.dh_potential_basis`, base parameters only) plus the
per-joint degree-4 polynomials per direction of MLSE4POL. Through the loader the arm is the
packaged one (``tests/test_any_arm.py``: gravity and passive loads equal in float64), and the
quick study gave identical numbers by both paths (docs/any-arm.md), so this script became an alias
of the one code path. Every other option of data_efficiency.py passes through; results.json
holds the ``arm`` record of ``--mjcf`` (file, joints, limits, friction, magnitudes).
"""
from __future__ import annotations

import sys
from pathlib import Path

from pkd_jax.experiment.cli import run_cli
from pkd_jax.arms.arm7 import arm7_xml_path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data_efficiency as study  # noqa: E402  (the study's command line)

ARM = "arm7"
OWN = ("--mjcf", "--disturbance", "--facts", "--basis", "--joints", "--limits", "--arm")
"""Options this alias sets (or that name another arm): not accepted on its command line."""


def arm_args() -> list[str]:
    """The data_efficiency.py options that make the study this arm's."""
    return ["--mjcf", str(arm7_xml_path()), "--disturbance", "file", "--facts", ARM, "--basis", "dh"]


def _own(argv) -> list[str]:
    argv = list(argv or [])
    taken = [a for a in argv if a.split("=")[0] in OWN]
    if taken:
        raise ValueError(f"{taken[0].split('=')[0]} is set by this alias of data_efficiency.py --mjcf (the packaged "
                         f"7-DOF arm); for another arm run sweeps/data_efficiency.py --mjcf FILE")
    return [*arm_args(), *argv]


def parse(argv):
    """The command line of sweeps/data_efficiency.py --mjcf for this arm (its --quick sizes)."""
    return study.parse(_own(argv), mjcf=True, description=__doc__)


def main(argv=None) -> dict:
    return study.main(_own(argv))


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
