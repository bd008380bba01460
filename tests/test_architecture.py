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
    for m in mods:   # a package's __init__ is imported with any of its modules
        for i in list(graph[m]):
            parent = i.rsplit(".", 1)[0]
            if parent in mods and parent != m:
                graph[m].add(parent)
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
