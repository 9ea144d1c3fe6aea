"""The package's import graph: imports flow in data-flow order (docs/architecture.md), no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

import fastsmartway

PACKAGE = Path(fastsmartway.__file__).resolve().parent

# Each module's place in the data flow (depth -> sentences -> prompt -> reply -> command ->
# record -> shell). A module may import only modules of a lower or equal rank; the table is
# the one in docs/architecture.md.
RANKS: dict[str, int] = {
    "_version": 0,
    "errors": 0,
    "_checks": 1,
    "camera": 2,
    "_kernels": 3,
    "describe": 4,
    "clearance": 5,
    "episode": 6,
    "actions": 6,
    "chat": 7,
    "decisions": 8,
    "extraction": 8,
    "phases": 9,
    "reader": 10,
    "render": 10,
    "protocols": 11,
    "agent": 12,
    "scheduling": 12,
    "records": 13,
    "images": 14,
    "wire": 15,
    "tasks": 16,
    "hardware": 16,
    "perception": 16,
    "acting": 16,
    "recording": 16,
    "asking": 16,
    "early": 16,
    "navigator": 16,
    "client": 16,
    "sse": 16,
    "deadline": 16,
    "tagger": 16,
    "replay": 16,
    "testing": 16,
    "tokens": 16,
    "coordination": 16,
    "ratelimit": 16,
    "topdown": 16,
    "eval": 17,
    "factory": 17,
    "sim": 17,
    "habitat": 17,
    "robots": 17,
    "_warmup": 18,
    "view": 18,
    "_html": 18,
    "report_page": 18,
    "cli": 19,
}
SHELL_FROM = 16  # ranks from here on are the shell (IO); below it the pure core


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> list[str]:
    """The package modules an ``from ... import ...`` inside ``module`` names."""
    if node.level == 0:
        if not (node.module or "").startswith("fastsmartway"):
            return []
        base = (node.module or "").split(".")[1:]
    else:
        here = module.split(".") if module else []
        if not is_package:
            here = here[:-1]
        up = node.level - 1
        base = (here[: len(here) - up] if up else here) + (
            node.module.split(".") if node.module else []
        )
    if node.module is None or (node.level and not node.module):
        # "from . import a, b": each name is a module of that package
        return [".".join([*base, alias.name]) for alias in node.names]
    return [".".join(base)]


def _private_imports() -> list[str]:
    """``from .x import _name`` where ``x`` is another module: a private name crossing modules.
    (Private *modules*, ``_checks`` or ``_kernels``, are the package's own and may be imported.)"""
    found = []
    for path in PACKAGE.rglob("*.py"):
        module = _module_name(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom) or (node.module is None and node.level == 0):
                continue
            targets = _resolve(module, node, path.name == "__init__.py")
            if node.module is None or not targets or targets[0] == module:
                continue  # "from . import a": modules, not names
            if node.level == 0 and not node.module.startswith("fastsmartway"):
                continue
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(f"{module} imports {targets[0]}.{alias.name}")
    return sorted(found)


def _imports(top_level_only: bool) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        module = _module_name(path)
        tree = ast.parse(path.read_text(encoding="utf-8"))
        # module-level statements only for cycles (TYPE_CHECKING blocks and function bodies
        # run later or never); every import anywhere for the direction rules
        nodes = list(tree.body) if top_level_only else list(ast.walk(tree))
        targets: set[str] = set()
        for node in nodes:
            if isinstance(node, ast.ImportFrom):
                targets.update(_resolve(module, node, path.name == "__init__.py"))
        graph[module] = {t for t in targets if t != module}
    return graph


def _rank(module: str) -> int:
    return RANKS[module.split(".")[0]] if module else -1


def test_every_module_has_a_rank():
    """A new module must be placed in the data flow (this table and docs/architecture.md)."""
    unplaced = sorted(m for m in _imports(False) if m and m.split(".")[0] not in RANKS)
    assert unplaced == []


def test_no_upward_import():
    """No module imports one later in the data flow (core -> shell, geometry -> prompts, ...)."""
    upward = [
        f"{module} (rank {_rank(module)}) imports {target} (rank {_rank(target)})"
        for module, targets in _imports(False).items()
        if module  # the root package re-exports everything, lazily
        for target in targets
        if target and _rank(target) > _rank(module)
    ]
    assert upward == []


def test_core_never_imports_the_shell():
    """The pure core (ranks below the shell) imports nothing from the shell, not even lazily."""
    leaks = [
        f"{module} imports {target}"
        for module, targets in _imports(False).items()
        if module and _rank(module) < SHELL_FROM
        for target in targets
        if target and _rank(target) >= SHELL_FROM
    ]
    assert leaks == []


def test_no_import_cycles():
    """Module-level imports form a DAG (a cycle makes import order matter and breaks lazy loading)."""
    graph = _imports(True)
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                cycles.append([*stack[stack.index(target) :], target])
            elif target in graph and state.get(target) is None:
                visit(target, [*stack, target])
        state[node] = 2

    for node in sorted(graph):
        if state.get(node) is None:
            visit(node, [node])
    assert cycles == []


def test_the_check_sees_an_upward_import():
    """The graph reader resolves relative imports, so an upward import would be caught."""
    graph = _imports(False)
    assert "camera" in graph["describe"]
    assert "navigator" in graph["eval.runner"]
    assert _rank("navigator") > _rank("agent")


def test_no_module_imports_another_modules_private_names():
    """A private name (``_name``) stays in its module: the seam between modules is public."""
    assert _private_imports() == []


def test_the_private_import_check_sees_one(tmp_path):
    """The check is not vacuous: a module importing ``describe._kernel_input`` is reported."""
    package = tmp_path / "fastsmartway"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "describe.py").write_text("def _kernel_input(): pass\n")
    (package / "clearance.py").write_text("from .describe import _kernel_input, scan_views\n")
    (package / "cli.py").write_text("from . import _checks\nfrom ._checks import positive\n")
    globals()["PACKAGE"] = package
    try:
        assert _private_imports() == ["clearance imports describe._kernel_input"]
    finally:
        globals()["PACKAGE"] = Path(fastsmartway.__file__).resolve().parent


def _sizes() -> tuple[list[tuple[int, str]], list[tuple[int, str]], list[tuple[int, str]]]:
    modules, classes, functions = [], [], []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        name = _module_name(path)
        modules.append((text.count("\n"), name))
        for node in ast.walk(ast.parse(text)):
            size = (
                (node.end_lineno or node.lineno) - node.lineno + 1 if hasattr(node, "lineno") else 0
            )
            if isinstance(node, ast.ClassDef):
                classes.append((size, f"{name}.{node.name}"))
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                functions.append((size, f"{name}.{node.name}"))
    return modules, classes, functions


def test_rooms_a_maintainer_can_hold_in_their_head():
    """No module over 600 lines, no class over 400, no function over 80 and at most five over 60
    (docs/architecture.md, "Sizes")."""
    modules, classes, functions = _sizes()
    assert [m for m in modules if m[0] > 600] == []
    assert [c for c in classes if c[0] > 400] == []
    assert [f for f in functions if f[0] > 80] == []
    assert len([f for f in functions if f[0] > 60]) <= 5, sorted(f for f in functions if f[0] > 60)
