"""The house's boundaries, checked over the source with ``ast`` (ARCHITECTURE.md, "Boundaries").

Every import statement counts, at module level or inside a function: a function-local import hides a dependency
from a reader, so it is allowed only where it keeps a heavy dependency off a command's start-up path, and then a
comment on its line or the line above says so.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE_ROOTS = [ROOT / "src", ROOT / "plugins"]


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p, root): p for root in SOURCE_ROOTS for p in root.rglob("*.py")}


MODULES = _modules()


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """``(imported module, line, inside a function)`` for every import of a project module in ``path``; ``from a
    import b`` counts as an import of ``a.b`` where that is a module, else of ``a``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    local_lines = {
        node.lineno
        for fn in ast.walk(tree)
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef)
        for node in ast.walk(fn)
        if isinstance(node, ast.Import | ast.ImportFrom)
    }
    found = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [
                f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module for a in node.names
            ]
        for name in names:
            while name and name not in MODULES:
                name = name.rpartition(".")[0]
            if name:
                found.append((name, node.lineno, node.lineno in local_lines))
    return found


def _is_type_checking_only(path: Path, line: int) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        is_guard = isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"
        if is_guard and node.lineno <= line <= (node.end_lineno or node.lineno):
            return True
    return False


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        deps = set()
        for name, line, _ in _imports(path):
            if name == module or module.startswith(name + ".") or _is_type_checking_only(path, line):
                continue  # a package's own __init__ reached from inside it, or an import for type checkers only
            deps.add(name)
        graph[module] = deps
    return graph


GRAPH = _graph()


def _reachable(start: str) -> set[str]:
    seen, stack = set(), [start]
    while stack:
        for dep in GRAPH.get(stack.pop(), ()):
            if dep not in seen:
                seen.add(dep)
                stack.append(dep)
    return seen


def test_no_import_cycles() -> None:
    cycles = []
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for dep in sorted(GRAPH.get(module, ())):
            if state.get(dep) == 1:
                cycles.append(" -> ".join([*stack[stack.index(dep) :], dep]))
            elif dep not in state:
                visit(dep)
        stack.pop()
        state[module] = 2

    for module in sorted(GRAPH):
        if module not in state:
            visit(module)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "fodmp_cli" and len(parts) > 1 else None


@pytest.mark.parametrize(
    ("layer", "forbidden"),
    [
        ("runtime", {"train", "stages", "commands", "cli"}),  # inference never imports training
        ("serve", {"train", "stages", "commands", "cli"}),
        ("models", {"train", "stages", "runtime", "serve", "commands", "cli"}),
        ("train", {"stages", "runtime", "serve", "commands", "cli"}),
        ("data", {"train", "stages", "runtime", "serve", "commands", "cli", "models"}),
        ("recipe", {"train", "stages", "runtime", "serve", "commands", "cli", "models", "data"}),
        ("api", {name for name in {_layer(m) for m in MODULES} if name and name != "api"}),
    ],
)
def test_layers_import_only_downwards(layer: str, forbidden: set[str]) -> None:
    offenders = [
        f"{module} reaches {dep}"
        for module in MODULES
        if _layer(module) == layer
        for dep in sorted(_reachable(module))
        if _layer(dep) in forbidden
    ]
    assert not offenders, "\n".join(offenders)


def test_no_stage_imports_the_pipeline() -> None:
    offenders = [
        module
        for module in MODULES
        if module.startswith("fodmp_cli.stages.") and "fodmp_cli.stages.run" in GRAPH[module]
    ]
    assert not offenders, f"stages importing fodmp run's orchestrator: {offenders}"


def test_plugins_import_only_the_api_from_core() -> None:
    offenders = []
    for module, path in MODULES.items():
        if module.startswith("fodmp_cli"):
            continue
        own = module.split(".")[0]
        for name, line, _ in _imports(path):
            if name.startswith("fodmp_cli") and not name.startswith("fodmp_cli.api"):
                offenders.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
            elif not name.startswith("fodmp_cli") and name.split(".")[0] != own:
                offenders.append(f"{path.relative_to(ROOT)}:{line} imports another plugin, {name}")
    assert not offenders, "\n".join(offenders)


def test_function_local_imports_say_why() -> None:
    offenders = []
    for path in MODULES.values():
        lines = path.read_text(encoding="utf-8").splitlines()
        for name, line, local in _imports(path):
            if not local:
                continue
            # The comment sits on the import's line or above the block of imports it starts.
            above = line - 2
            while above >= 0 and (
                lines[above].strip().startswith(("from ", "import ", ")")) or lines[above].startswith(" " * 8)
            ):
                above -= 1
            if "#" not in lines[line - 1] and not (above >= 0 and lines[above].strip().startswith("#")):
                offenders.append(f"{path.relative_to(ROOT)}:{line} imports {name} inside a function without a comment")
    assert not offenders, "\n".join(offenders)


def test_the_check_sees_the_project() -> None:
    # A checker that found no modules, or no edges, would pass everything above.
    assert "fodmp_cli.runtime.policy" in MODULES and "fodmp_prodmp" in MODULES
    assert "fodmp_cli.models.student" in GRAPH["fodmp_cli.runtime.policy"]
