"""The import plan of docs/architecture.md, read from the source (ast): folders in order, a
module imports only from its own folder or the folders below it, no import circle, no hidden
(function-level) import of a pkd_jax module, scripts that import no other script, and a numpy
predictor whose import closure holds no JAX."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from conftest import REPO

PKG = REPO / "pkd_jax"
RANK = {"core": 0, "arms": 1, "recordings": 1, "teacher": 2, "experiment": 3, "deploy": 4, "studies": 5}
"""The folder order of docs/architecture.md; arms and recordings share a floor and import neither
each other."""


def _modules() -> dict[str, Path]:
    return {".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__"): p
            for p in PKG.rglob("*.py")}


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(imported pkd_jax module, at module level?) of every import in a file."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body} | {id(c) for n in tree.body if isinstance(n, ast.If) for c in n.body}
    mods = _modules()
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else node.module for a in node.names]
        for n in names:
            if n.split(".")[0] == "pkd_jax":
                out.append((n, id(node) in top))
    return out


def _folder(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in RANK) else None


def test_every_module_lives_in_a_role_folder():
    loose = [m for m in _modules() if m != "pkd_jax" and _folder(m) not in RANK]
    assert not loose, f"modules outside the role folders {sorted(RANK)}: {loose}"


def test_no_import_runs_upward_or_sideways():
    bad = []
    for mod, path in _modules().items():
        src = _folder(mod)
        for imp, _ in _imports(path):
            dst = _folder(imp)
            if src is None or dst is None or src == dst:
                continue
            if RANK[dst] > RANK[src] or (RANK[dst] == RANK[src]):
                bad.append(f"{mod} -> {imp}")
    assert not bad, "imports against the folder order of docs/architecture.md:\n" + "\n".join(bad)


def test_no_hidden_import_of_a_pkd_jax_module():
    hidden = [f"{mod} -> {imp}" for mod, path in _modules().items() for imp, top in _imports(path) if not top]
    assert not hidden, "function-level imports of pkd_jax modules:\n" + "\n".join(hidden)


def test_no_import_circle():
    mods = _modules()
    graph = {m: {i for i, _ in _imports(p) if i in mods and i != m} for m, p in mods.items()}
    for m in mods:   # a package's __init__ is imported with any of its modules ...
        for i in list(graph[m]):
            parent = i.rsplit(".", 1)[0]
            if parent in mods and parent != m and not m.startswith(parent + "."):
                graph[m].add(parent)
    # ... except by a module of that package: its package is initialised before it, and an
    # __init__ that re-exports its modules imports them in its own order (a module importing a
    # name of its package's __init__ is an explicit edge and still closes a circle)
    state, cycle = {}, []

    def visit(m, stack):
        state[m] = 1
        for n in graph[m]:
            if state.get(n) == 1:
                cycle.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in mods:
        if m not in state:
            visit(m, [m])
    assert not cycle, f"import circles: {cycle[:3]}"


def test_scripts_import_no_script_and_touch_no_sys_path():
    names = {p.stem for p in (REPO / "sweeps").glob("*.py")}
    for p in (REPO / "sweeps").glob("*.py"):
        text = p.read_text()
        assert "sys.path" not in text, f"{p.name} changes sys.path"
        tree = ast.parse(text)
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            assert not set(m.split(".")[0] for m in mods) & names, f"{p.name} imports another script: {mods}"


def test_the_numpy_predictor_imports_no_jax():
    code = ("import sys; import pkd_jax.deploy.numpy_model, pkd_jax.deploy.settings; "
            "bad = sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'jaxlib'))); print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"the numpy predictor's import closure holds {out.stdout.strip()}"


def test_the_package_hands_on_the_research_api():
    import pkd_jax
    from pkd_jax.core.train import make_train
    assert pkd_jax.make_train is make_train
    assert {"Samples", "TrainConfig", "hyper", "make_train", "predict"} <= set(pkd_jax.__all__)


def _floor_rows() -> dict[str, str]:
    """{folder: its modules cell} of the floors table of docs/architecture.md."""
    rows = {}
    for line in (REPO / "docs" / "architecture.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].isdigit() and cells[1].strip("`/") in RANK:
            rows[cells[1].strip("`/")] = cells[2]
    return rows


def test_the_floors_table_lists_every_module_and_nothing_else():
    """Every module of a role folder (and of its subfolders) is named in its row of the floors
    table, and every name there is a module or a subfolder of that folder."""
    import re
    rows = _floor_rows()
    assert set(rows) == set(RANK), sorted(rows)
    for folder, cell in rows.items():
        named = set(re.findall(r"`([a-z_0-9]+)/?`", cell))
        root = PKG / folder
        dirs = {p.name for p in root.iterdir() if p.is_dir() and p.name != "__pycache__"}
        here = {p.stem for p in root.rglob("*.py") if p.stem != "__init__"}
        missing, unknown = here - named, named - here - dirs
        assert not missing, f"{folder}/: modules not in docs/architecture.md's floors table: {sorted(missing)}"
        assert not unknown, f"{folder}/: names in docs/architecture.md's floors table that are no module: {sorted(unknown)}"


def test_every_path_the_architecture_page_names_exists():
    """A backticked path of docs/architecture.md (a file under the repository, a module path of
    the package like ``core/train.py``, or a subfolder of a role folder like ``drift/``) exists."""
    import re
    text = (REPO / "docs" / "architecture.md").read_text()
    bad = []
    for token in re.findall(r"`([^`\s]+)`", text):
        if "/" not in token or token.startswith(("http", "../")) or "<" in token or "*" in token:
            continue
        path = token.split(":")[0]
        if not any((base / path).exists() for base in (REPO, PKG, *(d for d in PKG.iterdir() if d.is_dir()))):
            bad.append(token)
    assert not bad, f"paths named in docs/architecture.md that do not exist: {bad}"


# ------------------------------------------------------------------------------ the study contract
STUDY_SHARED = {"pkd_jax.studies.sim_arms"}
"""Modules of studies/ that are no study: the shared choice of a simulated arm."""
KNOWN_STUDY_IMPORTS: dict = {}
"""Imports of one study by another that the contract does not allow yet, each with its reason;
the test fails once one is gone, so that the entry goes with it."""
KNOWN_UNVALIDATED: dict = {}
"""Entry points that do not validate their Config yet (each with its reason)."""
ENTRY_POINTS = ("run", "run_on")


def _study_of(mod: str) -> str | None:
    """The study unit of a module of studies/ (``pkd_jax.studies.<unit>``: a module or a
    package), None for a module outside studies/ or a shared one (:data:`STUDY_SHARED`)."""
    parts = mod.split(".")
    if len(parts) < 3 or parts[1] != "studies":
        return None
    unit = ".".join(parts[:3])
    return None if unit in STUDY_SHARED else unit


def test_no_study_imports_another():
    """A study (a module of studies/ or a package like drift/) imports only its own modules,
    the shared studies.sim_arms and the floors below; the known exceptions are named."""
    bad, seen = [], set()
    for mod, path in _modules().items():
        src = _study_of(mod)
        if src is None:
            continue
        for imp, _ in _imports(path):
            dst = _study_of(imp)
            if dst is None or dst == src:
                continue
            if (src, dst) in KNOWN_STUDY_IMPORTS:
                seen.add((src, dst))
            else:
                bad.append(f"{mod} -> {imp}")
    assert not bad, "a study imports another:\n" + "\n".join(bad)
    assert seen == set(KNOWN_STUDY_IMPORTS), f"known exceptions no longer there: {set(KNOWN_STUDY_IMPORTS) - seen}"


def _contract_rows() -> list[list[str]]:
    """The rows of docs/architecture.md's study contract table (study, Config, run, script)."""
    text = (REPO / "docs" / "architecture.md").read_text()
    part = text[text.index("## The study contract"):]
    rows = []
    for line in part.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and "`" in cells[1]:
            rows.append(cells)
        elif rows and not line.startswith("|"):
            break
    return rows


def _configs() -> dict[str, str]:
    """{``studies.<module>.<Class>``: module} of every study Config: a class of studies/ with an
    ``OPTIONS`` table (ast; nested Configs of studies.sim_arms are named in the table too)."""
    out = {}
    for mod, path in _modules().items():
        if _folder(mod) != "studies":
            continue
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and any(
                    isinstance(b, ast.Assign) and any(getattr(t, "id", None) == "OPTIONS" for t in b.targets)
                    for b in node.body):
                out[f"{mod.removeprefix('pkd_jax.')}.{node.name}"] = mod
    return out


def test_every_study_config_and_script_is_in_the_contract_table_and_builds_no_parser():
    """Every study Config is named in the contract table; every study's script there builds its
    options through experiment.config.study_main (no argparse of its own), and no module of
    studies/ builds a parser."""
    import re
    rows = _contract_rows()
    table = " ".join(" ".join(r) for r in rows)
    named = lambda c: re.search(rf"`studies\.{c.split('.')[1]}(\.[a-z_]+)*\.{c.rsplit('.', 1)[1]}`", table)
    missing = [c for c in _configs() if not named(c)]
    assert not missing, f"study Configs not in docs/architecture.md's contract table: {missing}"
    for mod, path in _modules().items():
        if _folder(mod) == "studies":
            text = path.read_text()
            assert "argparse" not in text and "study_parser(" not in text and "add_config_options(" not in text, \
                f"{mod} builds a command line (the script's study_main does)"
    scripts = {s for r in rows for s in re.findall(r"`sweeps/([a-z_0-9]+)\.py`", r[3])}
    scripts |= {s for r in rows for s in re.findall(r"\(`([a-z_0-9]+)\.py`\)", r[3])}
    assert len(scripts) >= len(rows)
    for name in scripts:
        text = (REPO / "sweeps" / f"{name}.py").read_text()
        assert "study_main(" in text and "argparse" not in text, f"sweeps/{name}.py builds its own parser"


def _functions(path: Path):
    return [n for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)]


def test_every_entry_point_validates_its_config_and_honours_recompute_or_takes_none():
    """A study's ``run`` (and its second entry point) calls ``.validate()`` on the Config it is
    given, and takes ``recompute`` only where it uses it (a study without cells takes none)."""
    configs = {c.rsplit(".", 1)[1] for c in _configs()}
    unvalidated, ignored, seen = [], [], set()
    for mod, path in _modules().items():
        if _folder(mod) != "studies":
            continue
        for fn in _functions(path):
            if fn.name not in ENTRY_POINTS:
                continue
            args = fn.args.args + fn.args.kwonlyargs
            cfg = [a.arg for a in args if a.annotation is not None and ast.unparse(a.annotation) in configs]
            if not cfg:
                continue
            calls = {(ast.unparse(n.func.value), n.func.attr) for n in ast.walk(fn)
                     if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
            if (cfg[0], "validate") not in calls:
                if (mod, fn.name) in KNOWN_UNVALIDATED:
                    seen.add((mod, fn.name))
                else:
                    unvalidated.append(f"{mod}.{fn.name}")
            if any(a.arg == "recompute" for a in args):
                used = any(isinstance(n, ast.Name) and n.id == "recompute" for n in ast.walk(fn))
                if not used:
                    ignored.append(f"{mod}.{fn.name}")
    assert not unvalidated, f"entry points that do not validate their Config: {unvalidated}"
    assert not ignored, f"entry points that take recompute and ignore it: {ignored}"
    assert seen == set(KNOWN_UNVALIDATED), f"known exceptions no longer there: {set(KNOWN_UNVALIDATED) - seen}"


def test_a_studys_second_entry_point_has_one_name():
    """Besides ``run(cfg, out)`` a study's public entry point for data in hand is ``run_on``: no
    other function of ``studies/`` named ``run_<something>`` writes a study's folder (takes ``out``)."""
    others = []
    for mod, path in _modules().items():
        if not mod.startswith("pkd_jax.studies."):
            continue
        for fn in ast.parse(path.read_text()).body:
            if (isinstance(fn, ast.FunctionDef) and fn.name.startswith("run_") and fn.name != "run_on"
                    and "out" in [a.arg for a in fn.args.args + fn.args.kwonlyargs]):
                others.append(f"{mod}.{fn.name}")
    assert not others, f"second entry points not named run_on: {others}"
