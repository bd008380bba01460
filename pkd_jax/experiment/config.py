"""The study contract: a study is a frozen ``Config`` (a NamedTuple) and ``run(cfg, out, *,
recompute=False) -> results``; its script's options are built from that Config here.

A study's Config carries, beside its fields and their defaults,

- ``OPTIONS``: field -> :class:`Opt`, the command-line option of each field a user sets (its
  help text; defaults are read off the Config, never written twice);
- ``quick()``: the smoke-run preset (``--quick``), a classmethod;
- ``validate()``: every check the command line makes, raising ``ValueError`` with a message
  that names the option and the value; returns the checked (normalised) Config, so that a
  Python caller gets the same defaults and the same checks as the CLI.

A field whose default is itself such a Config (the simulated arm's choice, say) contributes its
own options, their help naming the defaults of that nested instance (a help text's
``{default}`` is the instance's value, or the nested Config's ``SHOWN_DEFAULTS`` entry where the
value is None); :func:`config_from_args` rebuilds it from that default, and the outer
``validate`` validates it. A study without cells has a ``run`` without ``recompute`` and its
script no ``--recompute``. :func:`study_parser` / :func:`study_main` make a script of a study a
few lines.
"""
from __future__ import annotations

import argparse
import inspect
from typing import Any, Callable, NamedTuple, Sequence

__all__ = ["Opt", "RUN_OPTIONS", "add_config_options", "check_group", "check_positive", "check_run_fields",
           "config_from_args", "flag", "has_cells", "is_config", "require", "study_main", "study_parser"]


class Opt(NamedTuple):
    """The command-line option of one Config field."""

    help: str
    flags: tuple = ()                 # option strings (default: "--" + the field name with dashes)
    type: Callable | None = None      # the (element) type; default: that of the field's default value
    metavar: str | None = None
    choices: tuple | None = None
    negate: bool = False              # a bool field defaulting to True: the flag sets it to False
    quick: bool = True                # say the quick preset's value in the help
    many: bool = False                # several values (always so for a tuple default)


def flag(cls, field: str) -> str:
    """The option string of a Config field (the one named in error messages)."""
    opt = getattr(cls, "OPTIONS", {}).get(field)
    return opt.flags[0] if opt is not None and opt.flags else "--" + field.replace("_", "-")


def is_config(x) -> bool:
    """A study Config (or its class): a NamedTuple with ``OPTIONS``."""
    return hasattr(x, "_fields") and isinstance(getattr(x, "OPTIONS", None), dict)


def require(ok: bool, message: str) -> None:
    """``ValueError(message)`` unless ``ok`` (the checks of ``Config.validate``)."""
    if not ok:
        raise ValueError(message)


def check_group(value, name: str = "--group"):
    """A members' grouping: "auto", "all" / None (one vmapped call) or an int >= 1 (a numeric
    string is taken as one); ValueError otherwise."""
    if value in ("auto", None):
        return value
    if value == "all":
        return None
    g = value if isinstance(value, int) and not isinstance(value, bool) else None
    if g is None and isinstance(value, str) and value.strip().isdigit():
        g = int(value)
    require(g is not None and g >= 1, f"{name} must be 'auto', 'all' or an integer >= 1, got {value!r}")
    return g


RUN_OPTIONS = {
    "chunk": Opt("train all members in one vmapped batch and drop the stopped ones every CHUNK epochs (0 or "
                 "none: no chunks; then --group applies)", type=int),
    "group": Opt("members trained in lock-step, the groups one after another in the same call: 'auto' (groups of "
                 "about 15000 training rows on a CPU, all members on a GPU), 'all' (one vmapped call) or a number "
                 "(pkd_jax.experiment.runner.train_many)", quick=False),
    "teacher_batch": Opt("PKD's teacher loss on a fresh subset of N teacher samples per epoch (0: all of them, as "
                         "the paper; a change of the algorithm, docs/performance.md)", metavar="N", quick=False),
    "choose_tp": Opt("with --beyond: also these T^p (<= --teacher-samples) for every schedule, chosen on validation",
                     type=int, metavar="T_P", quick=False),
}
"""The options of the fields ``chunk``, ``group``, ``teacher_batch``, ``choose_tp`` that the
training studies share (checked by :func:`check_run_fields`)."""


def check_run_fields(cfg):
    """``cfg`` with ``chunk`` 0 -> None and ``group`` parsed; ValueError naming a bad one (needs
    the fields ``beyond`` and ``T_p`` where ``choose_tp`` is given)."""
    tp = getattr(cfg, "T_p", None)
    require(not cfg.choose_tp or cfg.beyond, "--choose-tp needs --beyond")
    require(not cfg.choose_tp or all(1 <= t <= tp for t in cfg.choose_tp),
            f"--choose-tp values must be in [1, --teacher-samples = {tp}], got {list(cfg.choose_tp)}")
    require(cfg.chunk is None or cfg.chunk >= 0, f"--chunk must be >= 0 epochs (0: one call), got {cfg.chunk}")
    require(cfg.teacher_batch >= 0, f"--teacher-batch must be >= 0 (0: all teacher samples), got {cfg.teacher_batch}")
    group = check_group(cfg.group)
    require(not cfg.chunk or group in ("auto", None),
            f"--chunk {cfg.chunk} drops members from one vmapped batch; it cannot be combined with --group {group}")
    return cfg._replace(chunk=cfg.chunk or None, group=group, choose_tp=tuple(cfg.choose_tp))


def check_positive(cfg, *fields: str, least: int = 1) -> None:
    """ValueError naming the first of ``fields`` below ``least``."""
    for f in fields:
        v = getattr(cfg, f)
        require(v >= least, f"{flag(type(cfg), f)} must be >= {least}, got {v}")


def _fmt(v) -> str:
    if isinstance(v, (tuple, list)):
        return " ".join(map(str, v)) if v else "none"
    return str(v)


def _element_type(default, opt: Opt):
    if opt.type is not None:
        return opt.type
    if isinstance(default, (tuple, list)):
        return type(default[0]) if default else str
    if default is None or isinstance(default, str):
        return str
    return type(default)


def _help(cls, opt: Opt, name: str, value) -> str:
    """``opt.help`` with ``{default}`` replaced by the field's value (None: ``cls.SHOWN_DEFAULTS``)."""
    if "{default}" not in opt.help:
        return opt.help
    shown = value if value is not None else getattr(cls, "SHOWN_DEFAULTS", {}).get(name)
    return opt.help.replace("{default}", str(shown))


def add_config_options(ap, cls, group: str | None = None, instance=None) -> None:
    """One option per entry of ``cls.OPTIONS`` (and of every nested Config field), defaulting to
    None so that :func:`config_from_args` can tell a given option from an untouched one.
    ``instance``: the nested Config's default in the outer one, whose values the help names."""
    d = cls() if instance is None else instance
    q = cls.quick() if hasattr(cls, "quick") and instance is None else d
    g = ap.add_argument_group(group) if group else ap
    for name in cls._fields:
        default = getattr(d, name)
        if is_config(default):
            add_config_options(ap, type(default), getattr(type(default), "GROUP", None), default)
            continue
        opt = cls.OPTIONS.get(name)
        if opt is None:
            continue
        opt = opt._replace(help=_help(cls, opt, name, default))
        flags = opt.flags or ("--" + name.replace("_", "-"),)
        if isinstance(default, bool):
            if opt.negate:
                g.add_argument(*flags, dest=name, action="store_false", default=None, help=opt.help)
            else:
                g.add_argument(*flags, dest=name, action="store_true", default=None, help=opt.help)
            continue
        shown = f"default {_fmt(default)}" if default not in (None, ()) else ""
        if opt.quick and getattr(q, name) != default:
            shown += ("; " if shown else "") + f"--quick {_fmt(getattr(q, name))}"
        kw = dict(dest=name, default=None, type=_element_type(default, opt), metavar=opt.metavar,
                  help=opt.help + (f" ({shown})" if shown else ""))
        if opt.many or isinstance(default, (tuple, list)):
            kw["nargs"] = "+"
        if opt.choices is not None:
            kw["choices"] = opt.choices
        g.add_argument(*flags, **kw)


def config_from_args(cls, a: argparse.Namespace, default=None):
    """The validated Config of parsed options: its nested Configs first (each from its default in
    ``cls()``), then ``cls.quick(**nested)`` with ``--quick`` (else ``cls(**nested)``) with every
    given option replaced (lists become tuples). ``default``: the instance a nested Config starts
    from. Raises ValueError (a user error) from ``validate``."""
    d = cls()
    nested = {name: config_from_args(type(getattr(d, name)), a, getattr(d, name))
              for name in cls._fields if is_config(getattr(d, name))}
    if default is not None:
        start = default._replace(**nested)
    else:
        start = cls.quick(**nested) if getattr(a, "quick", False) and hasattr(cls, "quick") else cls(**nested)
    given = {}
    for name in cls._fields:
        if name in cls.OPTIONS and name not in nested and getattr(a, name, None) is not None:
            v = getattr(a, name)
            given[name] = tuple(v) if isinstance(v, list) else v
    cfg = start._replace(**given)
    return cfg.validate() if hasattr(cfg, "validate") and default is None else cfg


def study_parser(cls, description: str, *, out: bool = True, recompute: bool = True,
                 out_default: str | None = None) -> argparse.ArgumentParser:
    """The parser of a study's script: ``--out`` (required, or ``out_default``), ``--quick`` (if
    the Config has a preset), the Config's options and ``--recompute`` (unless ``recompute`` is
    False: a study without cells)."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    if out and out_default is None:
        ap.add_argument("--out", required=True, help="output folder")
    elif out:
        ap.add_argument("--out", default=out_default, help=f"output folder (default {out_default})")
    if hasattr(cls, "quick"):
        ap.add_argument("--quick", action="store_true", help="the smoke-run preset (the --quick values below)")
    add_config_options(ap, cls)
    if recompute:
        ap.add_argument("--recompute", action="store_true", help="recompute every cell, ignoring OUT/cells")
    return ap


def has_cells(run: Callable) -> bool:
    """Whether a study's ``run`` takes ``recompute`` (a study with resumable cells)."""
    return "recompute" in inspect.signature(run).parameters


def study_main(cls, run: Callable, description: str, argv: Sequence[str] | None = None, *,
               out_default: str | None = None) -> Any:
    """Parse ``argv`` with :func:`study_parser` (``--recompute`` where ``run`` takes it,
    :func:`has_cells`), build and validate the Config, ``run(cfg, out[, recompute=...], argv=argv)``."""
    cells = has_cells(run)
    a = study_parser(cls, description, recompute=cells, out_default=out_default).parse_args(argv)
    cfg = config_from_args(cls, a)
    return run(cfg, a.out, recompute=a.recompute, argv=argv) if cells else run(cfg, a.out, argv=argv)
