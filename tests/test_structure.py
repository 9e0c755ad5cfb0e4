"""The structure of the package: no import circles, small modules, and an analysis that changes nothing."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import servocon
from servocon import RestToRest

PACKAGE = Path(servocon.__file__).resolve().parent
MAX_LINES = 400
# Modules allowed over MAX_LINES while they are being split. This list must become empty.
OVER_LONG_ALLOWED: set[str] = set()


def _modules(package: Path = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """``{dotted name: (file, is a package)}`` of every module of the package in the directory ``package``."""
    modules = {}
    for path in package.rglob("*.py"):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        modules[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return modules


def _resolve(name: str, modules) -> str | None:
    """The servocon module that ``import name`` runs (the longest prefix that is a module), or None."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """``{module: modules it imports}`` within the package, from every ``import`` and ``from ... import`` of
    the source: at module level, inside functions and in ``if TYPE_CHECKING:`` blocks alike (a lazy import
    only hides a circle until it runs)."""
    modules = _modules(package)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, (path, is_package) in modules.items():
        package = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parents = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join([*parents, *([node.module] if node.module else [])])
                # ``from a import b`` imports the module a.b if there is one, else the name b of module a.
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names
                ]
            else:
                continue
            for target in targets:
                resolved = _resolve(target, modules)
                if resolved is not None and resolved != name:
                    graph[name].add(resolved)
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, successors = work[-1]
            for successor in successors:
                if successor not in index:
                    index[successor] = low[successor] = len(index)
                    stack.append(successor)
                    on_stack.add(successor)
                    work.append((successor, iter(sorted(graph[successor]))))
                    break
                if successor in on_stack:
                    low[node] = min(low[node], index[successor])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        circles.append(sorted(component))
    return circles


def test_the_circle_finder_finds_circles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a", "e"}, "e": {"d"}, "f": set()}
    assert sorted(import_circles(graph)) == [["a", "b", "c"], ["d", "e"]]


def test_the_import_graph_sees_lazy_relative_and_type_checking_imports(tmp_path):
    sources = {
        "__init__.py": "from pkg.a import f\n",
        "a.py": "def f():\n    from pkg import b\n",
        "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .sub.c import C\n",
        "sub/__init__.py": "",
        "sub/c.py": "import numpy\nfrom .. import a\nfrom pkg.sub import d\n",
        "sub/d.py": "import pkg.a.f\n",
    }
    for name, text in sources.items():
        (tmp_path / "pkg" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "pkg" / name).write_text(text)
    assert import_graph(tmp_path / "pkg") == {
        "pkg": {"pkg.a"},
        "pkg.a": {"pkg.b"},
        "pkg.b": {"pkg.sub.c"},
        "pkg.sub": set(),
        "pkg.sub.c": {"pkg.a", "pkg.sub.d"},
        "pkg.sub.d": {"pkg.a"},
    }
    assert import_circles(import_graph(tmp_path / "pkg")) == [["pkg.a", "pkg.b", "pkg.sub.c", "pkg.sub.d"]]


def test_no_import_circles():
    assert import_circles(import_graph()) == []


def test_no_module_over_400_lines():
    lengths = {
        path.relative_to(PACKAGE.parent).as_posix(): len(path.read_text(encoding="utf-8").splitlines())
        for path, _ in _modules().values()
    }
    too_long = {name: n for name, n in lengths.items() if n > MAX_LINES and name not in OVER_LONG_ALLOWED}
    assert too_long == {}
    # An allowed module that is gone or has been split below the limit must leave the list.
    assert {name for name in OVER_LONG_ALLOWED if lengths.get(name, 0) <= MAX_LINES} == set()


def _auto_smoothness(problem):
    """The problem on its own maneuver with ``smoothness="auto"``."""
    tr = problem.trajectory
    return problem.with_trajectory(RestToRest(tr.start, tr.end, tr.duration, tr.t_start, smoothness="auto"))


def _state(problem):
    tr = problem.trajectory
    return (id(tr), tr.smoothness, tr.auto_smoothness, dict(problem.parameters), problem.parameter_vector.tolist())


@pytest.mark.parametrize("name", ["crane2d", "two-mass"])
def test_analyze_and_solve_leave_the_problem_unchanged(name):
    problem = _auto_smoothness(servocon.load(name))
    trajectory = problem.trajectory
    before = _state(problem)
    problem.analyze()
    assert problem.trajectory is trajectory
    assert _state(problem) == before
    problem.solve()
    assert problem.trajectory is trajectory
    assert _state(problem) == before


# -- no object writes another's state -----------------------------------------------------------------------------
# Methods of a dict that only read it: ``X.__dict__.get(k)`` (or ``vars(X).items()``) looks, it does not write.
READING_METHODS = {"get", "items", "keys", "values", "copy"}
# Functions that read a namespace given to them: ``dict(vars(X))`` copies it.
READING_FUNCTIONS = {"dict", "list", "tuple", "set", "sorted", "len", "copy", "deepcopy"}


def _is_self(node: ast.AST) -> bool:
    return isinstance(node, ast.Name) and node.id == "self"


def _foreign_namespace(node: ast.AST) -> bool:
    """``X.__dict__`` or ``vars(X)`` with ``X`` not ``self``: the namespace of another object."""
    if isinstance(node, ast.Attribute) and node.attr == "__dict__":
        return not _is_self(node.value)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "vars":
        return len(node.args) == 1 and not _is_self(node.args[0])
    return False


def _reads_only(node: ast.AST, parent: ast.AST | None, grandparent: ast.AST | None) -> bool:
    """Whether the namespace ``node`` is only read where it stands: a reading method called on it, a
    membership test, a subscript that is loaded, or the argument of a copy (``dict(vars(x))``)."""
    if isinstance(parent, ast.Attribute) and parent.value is node:
        return parent.attr in READING_METHODS and isinstance(grandparent, ast.Call) and grandparent.func is parent
    if isinstance(parent, ast.Compare):
        return node is not parent.left and all(isinstance(op, ast.In | ast.NotIn) for op in parent.ops)
    if isinstance(parent, ast.Subscript) and parent.value is node:
        return isinstance(parent.ctx, ast.Load)
    if isinstance(parent, ast.Call) and node in parent.args:
        function = parent.func
        name = function.id if isinstance(function, ast.Name) else getattr(function, "attr", None)
        return name in READING_FUNCTIONS
    return False  # bound to a name, returned, written through: it may be written


def _foreign_setattr(node: ast.AST) -> bool:
    """``object.__setattr__(X, ...)`` with ``X`` not ``self``."""
    return (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "__setattr__"
        and isinstance(node.func.value, ast.Name)
        and node.func.value.id == "object"
        and bool(node.args)
        and not _is_self(node.args[0])
    )


def foreign_state_writes(package: Path = PACKAGE) -> list[str]:
    """``"file:line: source"`` of every place in the package's modules that may write the state of another
    object: its ``__dict__`` (or ``vars()``) used other than for reading, or ``object.__setattr__`` on it."""
    offences = []
    for path, _ in sorted(_modules(package).values()):
        source = path.read_text(encoding="utf-8")
        tree = ast.parse(source)
        parents: dict[ast.AST, ast.AST] = {}
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                parents[child] = node
        for node in ast.walk(tree):
            parent = parents.get(node)
            grandparent = parents.get(parent) if parent is not None else None
            if (_foreign_namespace(node) and not _reads_only(node, parent, grandparent)) or _foreign_setattr(node):
                where = path.relative_to(package.parent).as_posix()
                offences.append((where, node.lineno, ast.get_source_segment(source, node)))
    return [f"{where}:{line}: {text}" for where, line, text in sorted(offences)]


def test_the_state_write_finder_finds_writes(tmp_path):
    source = (
        "def f(problem, other, x):\n"
        "    problem.__dict__.setdefault('_cache', {})\n"  # 2
        "    other.__dict__.update(dict(x.__dict__))\n"  # 3: update writes; dict() only reads x.__dict__
        "    other.__dict__['k'] = 1\n"  # 4
        "    object.__setattr__(other, 'k', 1)\n"  # 5
        "    vars(other)['k'] = 1\n"  # 6
        "    cache = problem.__dict__\n"  # 7: a name for it, written through later perhaps
        "    problem.compiled.__dict__.__setitem__('k', 1)\n"  # 8
        "    helper(other.__dict__)\n"  # 9: given to a function that may write it
        "    return problem.__dict__.get('_cache'), 'k' in other.__dict__, dict(vars(x))\n"
        "class A:\n"
        "    def g(self):\n"
        "        self.__dict__.setdefault('_own', {})\n"
        "        object.__setattr__(self, 'k', 1)\n"
    )
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "m.py").write_text(source)
    lines = [int(offence.split(":")[1]) for offence in foreign_state_writes(tmp_path / "pkg")]
    assert lines == [2, 3, 4, 5, 6, 7, 8, 9]


def test_no_object_writes_another_objects_state():
    offences = "\n".join(foreign_state_writes())
    assert not offences, f"Writes into another object's state (ask the owner's cache instead):\n{offences}"
