"""Command-line conventions of the sweep scripts: shared options, and user errors as one line
``error: ...`` with exit status 2 (argparse's convention), never a traceback."""
from __future__ import annotations


def add_run_options(ap) -> None:
    """``--chunk``, ``--group`` and ``--choose-tp`` of the study scripts (checked by
    :func:`check_run_options`)."""
    ap.add_argument("--chunk", type=int, default=0,
                    help="train all members in one vmapped batch and drop the stopped ones every CHUNK epochs "
                         "(0, the default: no chunks; then --group applies)")
    ap.add_argument("--group", default="auto",
                    help="members trained in lock-step, the groups one after another in the same call: 'auto' "
                         "(default: groups of about 15000 training rows on a CPU, all members on a GPU), 'all' "
                         "(one vmapped call) or a number (pkd_jax.experiment.runner.train_many)")
    ap.add_argument("--teacher-batch", type=int, default=0, metavar="N",
                    help="PKD's teacher loss on a fresh subset of N teacher samples per epoch (0, the default: "
                         "all of them, as the paper; a change of the algorithm, docs/performance.md)")
    ap.add_argument("--choose-tp", type=int, nargs="+", default=(), metavar="T_P",
                    help="with --beyond: also these T^p (<= --teacher-samples) for every schedule, chosen on validation")


def check_run_options(ap, a) -> None:
    """``ap.error`` naming a bad ``--chunk`` / ``--choose-tp`` (needs ``a.beyond``, ``a.teacher_samples``)."""
    if a.choose_tp and not a.beyond:
        ap.error("--choose-tp needs --beyond")
    if a.choose_tp and not all(1 <= t <= a.teacher_samples for t in a.choose_tp):
        ap.error(f"--choose-tp values must be in [1, --teacher-samples = {a.teacher_samples}], got {list(a.choose_tp)}")
    if a.chunk < 0:
        ap.error(f"--chunk must be >= 0 epochs (0: one call), got {a.chunk}")
    if a.teacher_batch < 0:
        ap.error(f"--teacher-batch must be >= 0 (0: all teacher samples), got {a.teacher_batch}")
    a.group = parse_group(ap, a.group)
    if a.chunk and a.group not in ("auto", None):
        ap.error(f"--chunk {a.chunk} drops members from one vmapped batch; it cannot be combined with --group {a.group}")


def parse_group(ap, text):
    """``--group``: "auto", "all" (-> None) or an int >= 1; ``ap.error`` otherwise."""
    if text in ("auto", None):
        return text
    if text == "all":
        return None
    try:
        g = int(text)
    except (TypeError, ValueError):
        g = 0
    if g < 1:
        ap.error(f"--group must be 'auto', 'all' or an integer >= 1, got {text!r}")
    return g


class UserError(Exception):
    """A problem with what the user asked for or passed (a path, a file, a value), reported as
    one line ``error: ...`` and exit status 2 by :func:`run_cli`."""


USER_ERRORS = (UserError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, ValueError)
"""What :func:`run_cli` reports as a user error. The loaders and checks raise these with a
message that names the file, field or value; set ``PKD_DEBUG=1`` for the traceback."""


def run_cli(main, argv=None) -> int:
    """Call ``main(argv)``; a user error (:data:`USER_ERRORS`) prints ``<prog>: error: <message>``
    on stderr and returns 2, as argparse does for a bad option. ``sys.exit(run_cli(main))``."""
    import os
    import sys
    from pathlib import Path

    try:
        main(argv)
    except USER_ERRORS as e:
        if os.environ.get("PKD_DEBUG"):
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"{Path(sys.argv[0]).name}: error: {msg}", file=sys.stderr)
        return 2
    return 0
