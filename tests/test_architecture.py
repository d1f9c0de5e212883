"""The architecture's rules, checked on the source tree: layers, no import cycles, focused modules, docs that exist."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("l1quad", "sitl", "autopilot", "ground")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Project modules that `name` imports anywhere in its file (inside functions too)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in MODULES}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            if base in MODULES:
                found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}
    found.discard(name)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_ground_composes_the_step_and_never_calls_the_kernels():
    """The in-process path and the sweep fly `autopilot.flight.Autopilot` and `sitl.sim.SimBatch`: no law or plant
    kernel is called from ground/ (`control.step`, `dynamics.step`)."""
    pattern = re.compile(r"\b(ctl|control|dyn|dynamics)\.step\(")
    calls = sorted(name for name, path in MODULES.items() if name.startswith("ground.")
                   and pattern.search(path.read_text()))
    assert calls == []


def test_the_import_graph_is_read():
    assert "l1quad.mavlink.mav" in GRAPH["sitl.link"] and "autopilot.laws.layout" in GRAPH["autopilot.laws.params"]


def test_no_import_cycle():
    cycles = []
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for n in sorted(GRAPH[m]):
            if state.get(n) == 1:
                cycles.append(" -> ".join(stack[stack.index(n):] + [n]))
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [m])
    assert cycles == []


@pytest.mark.parametrize("a, b", [("sitl", "autopilot"), ("autopilot", "sitl"), ("l1quad", "sitl"),
                                  ("l1quad", "autopilot"), ("l1quad", "ground"), ("sitl", "ground"),
                                  ("autopilot", "ground")])
def test_layers(a, b):
    """sitl and autopilot never import each other; l1quad (the contracts) imports no process package."""
    crossing = sorted(f"{m} -> {n}" for m, deps in GRAPH.items() if m.split(".")[0] == a
                      for n in deps if n.split(".")[0] == b)
    assert crossing == []


def test_the_product_never_imports_the_test_harnesses():
    """testing/ (SitlProcess, the hostile GCS, the soak) is not installed: no product module may import it."""
    pattern = re.compile(r"^\s*(from|import) testing\b", re.M)
    assert sorted(name for name, path in MODULES.items() if pattern.search(path.read_text())) == []


def _project_imports(path: Path):
    """(line, module, name or None) of every import of a project module in `path`, inside functions too."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from ((node.lineno, a.name, None) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield from ((node.lineno, node.module, a.name) for a in node.names)


def test_every_import_of_a_project_module_resolves():
    """An import names a module (or a module's attribute) that exists: a moved module leaves no stale import, even
    in a function that no test happens to call."""
    import importlib
    roots = set(PACKAGES) | {"testing"}
    files = [p for pkg in sorted(roots) for p in (ROOT / pkg).rglob("*.py")]
    files += list((ROOT / "tests").glob("*.py")) + list((ROOT / "benchmarks").glob("*.py"))
    missing = []
    for path in files:
        for line, module, name in _project_imports(path):
            if module.split(".")[0] not in roots:
                continue
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError:
                missing.append(f"{path.relative_to(ROOT)}:{line} {module}")
                continue
            if name is not None and name != "*" and not hasattr(mod, name):
                try:
                    importlib.import_module(f"{module}.{name}")
                except ModuleNotFoundError:
                    missing.append(f"{path.relative_to(ROOT)}:{line} {module}.{name}")
    assert missing == []


def test_modules_stay_focused():
    long = sorted(f"{name} ({n} lines)" for name, path in MODULES.items()
                  if (n := len(path.read_text().splitlines())) > 500)
    assert long == []


def _cited_docs():
    texts = [p.read_text() for p in list(ROOT.glob("*.md")) + list((ROOT / "docs").glob("*.md"))]
    texts += [p.read_text() for p in MODULES.values()]
    return sorted({m for t in texts for m in re.findall(r"\bdocs/[\w./-]+\.md\b", t)})


def test_every_cited_document_is_in_the_repository():
    missing = [d for d in _cited_docs() if not (ROOT / d).exists()]
    assert missing == []


def test_nothing_outside_the_repository_is_cited():
    pattern = re.compile(r"EQUATIONS\.md|MAVLINK-NOTES|\.\./shared")
    files = list(MODULES.values()) + list(ROOT.glob("*.md")) + list((ROOT / "docs").glob("*.md"))
    assert sorted(str(p.relative_to(ROOT)) for p in files if pattern.search(p.read_text())) == []


MAX_FUNCTION_LINES = 80  # a function a reader holds in view (ruff's C901 bounds the complexity, pyproject.toml)
# "module.py:function" -> the one-line reason it must be longer (none today); a stale entry fails below
LONG_FUNCTIONS: dict[str, str] = {}
MAX_PACKAGE_MODULES = 12  # modules of one package level (its .py files but __init__.py): a room one can walk
# a package -> the one-line reason it must hold more (none today); a stale entry fails below
WIDE_PACKAGES: dict[str, str] = {}


def _function_sizes(source: str, rel: str):
    """(rel:name, number of lines from `def` to the last line of the body) of each function and method in
    `source`, nested ones too."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{rel}:{node.name}", node.end_lineno - node.lineno + 1


def _functions():
    """(file:name, number of lines) of every function and method of the product."""
    for path in sorted(MODULES.values()):
        yield from _function_sizes(path.read_text(), path.relative_to(ROOT).as_posix())


def _package_widths() -> dict[str, int]:
    """package directory (dotted) -> the number of its modules, __init__.py not counted."""
    dirs = {p.parent for p in MODULES.values()}
    return {".".join(d.relative_to(ROOT).parts): sum(1 for f in d.glob("*.py") if f.name != "__init__.py")
            for d in dirs}


def test_functions_stay_short():
    long = sorted(f"{name} ({n} lines)" for name, n in _functions()
                  if n > MAX_FUNCTION_LINES and name not in LONG_FUNCTIONS)
    assert long == []


def test_no_package_level_is_wide():
    wide = sorted(f"{pkg} ({n} modules)" for pkg, n in _package_widths().items()
                  if n > MAX_PACKAGE_MODULES and pkg not in WIDE_PACKAGES)
    assert wide == []


def test_the_size_checks_measure_what_they_bound():
    """A function's lines run from its `def` to its body's last line (decorators and the next blank line not
    counted; a method and a nested function measured on their own); a package's width counts its modules."""
    src = "@dec\ndef f(a,\n      b):\n    x = 1\n\n    def g():\n        return 2\n    return x\n\n\n" \
          "class K:\n    def m(self):\n        pass\n"
    assert sorted(_function_sizes(src, "x.py")) == [("x.py:f", 7), ("x.py:g", 2), ("x.py:m", 2)]
    assert "sitl.vehicles" not in _package_widths()  # the vehicles' TOML directory holds no module
    assert _package_widths()["sitl"] == len([p for p in (ROOT / "sitl").glob("*.py") if p.name != "__init__.py"])


def test_the_allowlists_hold_no_stale_entry():
    """An entry whose function got short, or whose package got narrow, is removed (so it cannot grow back)."""
    sizes = dict(_functions())
    widths = _package_widths()
    stale = sorted([f for f in LONG_FUNCTIONS if sizes.get(f, 0) <= MAX_FUNCTION_LINES] +
                   [p for p in WIDE_PACKAGES if widths.get(p, 0) <= MAX_PACKAGE_MODULES])
    assert stale == []
