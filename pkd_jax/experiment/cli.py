"""Command-line conventions of the sweep scripts: user errors as one line ``error: ...`` with
exit status 2 (argparse's convention), never a traceback. A study's options are built from its
Config (:mod:`pkd_jax.experiment.config`)."""
from __future__ import annotations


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
