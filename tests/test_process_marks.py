"""Every test that starts processes carries ``@pytest.mark.process`` (tests/conftest.py), read
from the test modules' source: ``-m "not process"`` must select only in-process tests.

tests/conftest.py fails collection for a test that uses a process-starting fixture without the
mark; this reads what a fixture cannot show: a module that imports or calls a way to start a
process (``ChildProcess``, ``subprocess``, ``start_stub``, the ``sim.fleet.runs`` runs,
``asyncio.create_subprocess_exec``, ``Mosquitto``, ...) marks at least one test, and each test
that reaches one (in its body, or through the module's own functions and fixtures it uses) is
marked.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import PROCESS_FIXTURES

TESTS = Path(__file__).resolve().parent

STARTERS = frozenset({
    "ChildProcess", "start_stub",  # tests/helpers
    "fleet_with_companion", "distributed_fleet", "planned_run",  # sim.fleet.runs
    "Mosquitto", "ManagedProcess", "companion_process", "run_fault",  # sim.fleet, sim.faults
    "subprocess", "create_subprocess_exec", "create_subprocess_shell", "Popen", "fork",
    "multiprocessing", "executable",  # sys.executable: a Python child
})
"""Names whose use starts a process (or builds one's command line, ``sys.executable``)."""


def _names(node: ast.AST) -> set[str]:
    found: set[str] = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name):
            found.add(n.id)
        elif isinstance(n, ast.Attribute):
            found.add(n.attr)
        elif isinstance(n, ast.arg):
            found.add(n.arg)
        elif isinstance(n, ast.alias):
            found.add((n.asname or n.name).split(".")[0])
    return found


def _is_process_mark(node: ast.AST) -> bool:
    return any(isinstance(n, ast.Attribute) and n.attr == "process"
               and isinstance(n.value, ast.Attribute) and n.value.attr == "mark"
               for n in ast.walk(node))


def _scan(path: Path) -> tuple[bool, bool, list[str]]:
    """(the module uses a starter, it marks something, its unmarked tests that reach one)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    starters = STARTERS | PROCESS_FIXTURES
    defs: dict[str, ast.AST] = {}
    tests: list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef, bool]] = []
    module_marked = False
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            defs[node.name] = node
            if node.name.startswith("test"):
                tests.append((node.name, node, False))
        elif isinstance(node, ast.ClassDef):
            defs[node.name] = node
            if node.name.startswith("Test"):
                class_marked = any(_is_process_mark(d) for d in node.decorator_list)
                tests += [(f"{node.name}::{m.name}", m, class_marked) for m in node.body
                          if isinstance(m, ast.FunctionDef | ast.AsyncFunctionDef)
                          and m.name.startswith("test")]
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                if isinstance(target, ast.Name):
                    defs[target.id] = node
                    if target.id == "pytestmark" and _is_process_mark(node):
                        module_marked = True

    def reaches(node: ast.AST, seen: set[str]) -> bool:
        for name in _names(node):
            if name in starters:
                return True
            if name in defs and name not in seen:
                seen.add(name)
                if reaches(defs[name], seen):
                    return True
        return False

    uses = bool(_names(tree) & starters)
    marked = module_marked or any(_is_process_mark(n) for n in ast.walk(tree)
                                  if not isinstance(n, ast.Assign))
    unmarked = [name for name, node, class_marked in tests
                if not (module_marked or class_marked
                        or any(_is_process_mark(d) for d in node.decorator_list))
                and reaches(node, {name})]
    return uses, marked, unmarked


MODULES = sorted(p for p in TESTS.glob("test_*.py") if p.name != Path(__file__).name)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.stem)
def test_a_module_that_starts_processes_marks_them(path: Path) -> None:
    uses, marked, unmarked = _scan(path)
    assert marked or not uses, (
        f"{path.name} imports or calls a way to start a process ({sorted(STARTERS)}) but no test "
        "carries @pytest.mark.process: mark the tests that start one (pytestmark = "
        "pytest.mark.process when all do)")
    assert not unmarked, (
        f"{path.name}: these tests reach a way to start a process without "
        f"@pytest.mark.process: {unmarked}")


def test_the_scan_sees_a_missing_mark(tmp_path: Path) -> None:
    """The check itself: an unmarked test module that starts a stub fails it, marked passes."""
    source = ("import pytest\nfrom tests.helpers.stub import start_stub\n\n\n"
              "def _up():\n    return start_stub()\n\n\n"
              "def test_pure():\n    assert 1\n\n\n"
              "{mark}def test_stub():\n    _up().stop()\n")
    bare = tmp_path / "test_bare.py"
    bare.write_text(source.format(mark=""))
    assert _scan(bare) == (True, False, ["test_stub"])
    marked = tmp_path / "test_marked.py"
    marked.write_text(source.format(mark="@pytest.mark.process\n"))
    assert _scan(marked) == (True, True, [])
    module = tmp_path / "test_module.py"
    module.write_text("import pytest\nimport subprocess\n\npytestmark = pytest.mark.process\n\n\n"
                      "def test_cli():\n    subprocess.run(['true'], check=True)\n")
    assert _scan(module) == (True, True, [])
