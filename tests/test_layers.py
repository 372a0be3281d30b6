"""The layout shows the loop: harvest/'s imports run down the layer order docs/architecture.md states,
and no module imports itself back through others; app/'s modules hold no import circle either, and
app/ may import harvest while harvest never imports app/.

Every import counts: at the top of a module, inside a function, under ``TYPE_CHECKING``. A circle hidden
in a function is still a circle. The layer table is read from docs/architecture.md itself, so the
document and this test cannot drift apart.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"


def module_names(package: Path) -> dict[str, Path]:
    """Dotted name -> file for every module of the package folder (``__init__`` is the package)."""
    names = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool, known: dict[str, Path]) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        here = module.split(".") if is_package else module.split(".")[:-1]
        here = here[: len(here) - (node.level - 1)]
        base = ".".join(here + ([node.module] if node.module else []))
    # `from pkg import sub` imports the submodule when there is one, else a name of pkg itself
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]


def import_graph(package: Path) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports, anywhere in its code."""
    known = module_names(package)
    top = package.name
    graph: dict[str, set[str]] = {}
    for module, path in known.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(node, module, path.name == "__init__.py", known):
                if target != top and not target.startswith(top + "."):
                    continue
                while target not in known and "." in target:  # a name inside a module: the module
                    target = target.rsplit(".", 1)[0]
                if target != module:
                    deps.add(target)
        graph[module] = deps
    return graph


def read_layers(markdown: str) -> list[tuple[str, list[str]]]:
    """The layer table of architecture.md, lowest first: (layer, its modules and packages)."""
    section = markdown.split("## Layers", 1)[1].split("\n## ", 1)[0]
    layers = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].isdigit():
            layers.append((cells[1], re.findall(r"`([\w.]+)`", cells[2])))
    assert layers, "architecture.md's ## Layers has no numbered rows"
    return layers


def layer_of(module: str, layers: list[tuple[str, list[str]]]) -> int | None:
    """The rank of the layer holding ``module``: the longest name in the table that is it or a package
    above it. The top package's own name stands for its ``__init__`` alone, so a new module is placed
    on purpose, never by default."""
    best, rank = "", None
    for i, (_, names) in enumerate(layers):
        for name in names:
            covers = "." in name and module.startswith(name + ".")
            if (module == name or covers) and len(name) > len(best):
                best, rank = name, i
    return rank


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def violations(package: Path, markdown: str) -> list[str]:
    """Everything wrong with the package's imports against the layer table, one line each."""
    layers = read_layers(markdown)
    graph = import_graph(package)
    problems = []
    for module in sorted(graph):
        if layer_of(module, layers) is None:
            problems.append(f"{module}: in no layer of architecture.md's table")
    for module, deps in sorted(graph.items()):
        mine = layer_of(module, layers)
        for dep in sorted(deps):
            theirs = layer_of(dep, layers)
            if mine is not None and theirs is not None and theirs > mine:
                problems.append(f"{module} ({layers[mine][0]}) imports {dep} ({layers[theirs][0]}), a higher layer")
    problems += [f"import circle: {' -> '.join(c)}" for c in circles(graph)]
    return problems


def test_harvest_imports_follow_the_layers_and_hold_no_circle():
    assert violations(ROOT / "harvest", ARCHITECTURE.read_text()) == []


def _imported(path: Path) -> list[str]:
    """Every module name ``path`` imports, anywhere in its code (a relative import: its module part)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append(node.module or "")
    return names


def script_graph(folder: Path) -> dict[str, set[str]]:
    """File stem -> the other modules of ``folder`` it imports. app/ is no package: Streamlit puts the
    folder on sys.path, so a page imports ``common`` or ``auth`` as a top-level module."""
    known = {path.stem: path for path in sorted(folder.glob("*.py"))}
    return {name: {top for target in _imported(path) if (top := target.split(".")[0]) in known and top != name}
            for name, path in known.items()}


def app_imports(package: Path, app: Path) -> list[str]:
    """Each import of an app/ module by the package, one line each: app/ renders and calls harvest,
    so harvest must never need it (nor its installed name, ``harvest._app``)."""
    app_names = {path.stem for path in app.glob("*.py")} | {app.name}
    found = []
    for path in sorted(package.rglob("*.py")):
        for target in _imported(path):
            if target.split(".")[0] in app_names or target == "harvest._app" or target.startswith("harvest._app."):
                found.append(f"{path.relative_to(package.parent)} imports {target}")
    return found


def test_app_modules_hold_no_import_circle_and_harvest_never_imports_app():
    graph = script_graph(ROOT / "app")
    assert "common" in graph and graph["common"], "the walk found no import between app/ modules"
    assert circles(graph) == []
    assert app_imports(ROOT / "harvest", ROOT / "app") == []


def test_the_app_check_finds_a_circle_between_scripts_and_harvest_importing_app(tmp_path):
    app = tmp_path / "app"
    app.mkdir()
    (app / "common.py").write_text("def who():\n    from auth import current_user\n")
    (app / "auth.py").write_text("import streamlit\n\ndef out():\n    from common import store\n")
    (app / "page.py").write_text("import common\nfrom harvest.store import MissionStore\n")
    assert circles(script_graph(app)) == [["auth", "common"]]
    package = _write(tmp_path, {"__init__.py": "", "base.py": "def f():\n    import common\n",
                                "top.py": "from harvest._app import main\n"})
    assert app_imports(package, app) == ["pkg/base.py imports common", "pkg/top.py imports harvest._app"]


def test_every_stage_package_names_its_entry_points():
    import importlib

    for name in ("merge", "onboard", "dataset", "evaluate", "model", "cli"):
        package = importlib.import_module(f"harvest.{name}")
        assert package.__doc__, f"harvest.{name} has no docstring"
        exported = getattr(package, "__all__", [])
        assert exported, f"harvest.{name}.__init__ names no entry point"
        for entry in exported:
            assert hasattr(package, entry), f"harvest.{name}.__all__ names {entry}, which it lacks"


TABLE = """# x
## Layers
| rank | layer | modules |
| --- | --- | --- |
| 1 | low | `pkg`, `pkg.base` |
| 2 | high | `pkg.top` |
## Next
"""


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root / "pkg"


def test_the_check_finds_a_circle_hidden_in_a_function_and_under_type_checking(tmp_path):
    package = _write(tmp_path, {
        "__init__.py": "",
        "base.py": "def f():\n    from pkg import other\n",
        "other.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.base import f\n",
        "top.py": "import pkg.base\n",
    })
    table = TABLE.replace("`pkg`, `pkg.base`", "`pkg`, `pkg.base`, `pkg.other`")
    assert violations(package, table) == ["import circle: pkg.base -> pkg.other"]


def test_the_check_finds_an_upward_import_and_an_unplaced_module(tmp_path):
    package = _write(tmp_path, {
        "__init__.py": "",
        "base.py": "from .top import g\n",  # relative imports count too
        "top.py": "def g():\n    pass\n",
        "stray.py": "",
    })
    assert violations(package, TABLE) == [
        "pkg.stray: in no layer of architecture.md's table",
        "pkg.base (low) imports pkg.top (high), a higher layer",
    ]
