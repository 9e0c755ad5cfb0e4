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


def _write_package(folder: Path, sources: dict[str, str]) -> None:
    for name, text in sources.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)


def test_the_import_graph_sees_lazy_relative_and_type_checking_imports(tmp_path):
    sources = {
        "__init__.py": "from pkg.a import f\n",
        "a.py": "def f():\n    from pkg import b\n",
        "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .sub.c import C\n",
        "sub/__init__.py": "",
        "sub/c.py": "import numpy\nfrom .. import a\nfrom pkg.sub import d\n",
        "sub/d.py": "import pkg.a.f\n",
    }
    _write_package(tmp_path / "pkg", sources)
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


# The stages of the package from the ground up: a folder (or top-level module) imports only from its own stage
# or the stages below it.  The data flows model -> problem -> analysis -> routes/solvers -> results ->
# verification -> files / CLI; the imports run the other way where a stage is a client of the stages it calls
# (the problem's solve() calls the routes, the routes the solvers), so the solvers, which never see mechanics,
# stand low, and the problem, the face of every analysis and solve, high.
STAGES = [
    {"exceptions", "version"},
    {"checks"},
    {"symbolic"},
    {"solvers"},
    {"model", "formulations", "files"},
    {"results"},
    {"analysis"},
    {"verification"},
    {"routes"},
    {"problem"},
    {"models"},
    {"tracking", "sweeps"},
    {"servocon"},  # the package's face: servocon/__init__.py
    {"reproduce"},  # the paper's case studies, through the public face
    {"cli"},
]
MAX_TOP_LEVEL_ENTRIES = 20


def _folder(module: str) -> str:
    """The top-level folder or module of the package that ``module`` belongs to (``servocon`` for the face)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def folder_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """``{folder: folders it imports}``, from the module graph."""
    folders: dict[str, set[str]] = {_folder(name): set() for name in graph}
    for name, targets in graph.items():
        for target in targets:
            if _folder(target) != _folder(name):
                folders[_folder(name)].add(_folder(target))
    return folders


def test_no_circles_between_folders():
    assert import_circles(folder_graph(import_graph())) == []


def test_every_folder_has_a_stage_and_imports_only_its_own_or_lower_stages():
    stage = {folder: level for level, folders in enumerate(STAGES) for folder in folders}
    graph = folder_graph(import_graph())
    assert set(graph) - set(stage) == set(), "a new top-level folder or module needs its place in STAGES"
    climbs = sorted(
        f"{folder} -> {target}"
        for folder, targets in graph.items()
        for target in targets
        if stage[target] > stage[folder]
    )
    assert climbs == [], "imports that climb back up a stage"


def test_the_package_top_level_has_at_most_20_entries():
    entries = sorted(
        path.name
        for path in PACKAGE.iterdir()
        if path.name != "__pycache__" and (path.suffix == ".py" or (path.is_dir() and any(path.glob("*.py"))))
    )
    assert len(entries) <= MAX_TOP_LEVEL_ENTRIES, entries


def test_the_stage_checks_see_a_climb(tmp_path):
    sources = {
        "__init__.py": "",
        "model/__init__.py": "",
        "model/a.py": "from pkg.cli import main\n",
        "cli/__init__.py": "",
        "cli/main.py": "from pkg.model import a\n",
    }
    _write_package(tmp_path / "pkg", sources)
    assert import_circles(folder_graph(import_graph(tmp_path / "pkg"))) == [["cli", "model"]]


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


# -- each default option is defined once -------------------------------------------------------------------

_NOT_LITERAL = object()


def _literal(node: ast.expr):
    """The value of a literal default (``1e-3``, ``-1.0``, ``True``), else a marker that equals nothing."""
    try:
        return ast.literal_eval(node)
    except ValueError:
        return _NOT_LITERAL


def literal_defaults(source: str) -> list[tuple[str, object, int]]:
    """``(name, value, line)`` of every parameter and class-level field of ``source`` whose default is a
    literal: ``def f(dt=1e-3)``, ``def f(*, dt=1e-3)``, ``dt: float = 1e-3`` and ``dt: float = field(default=1e-3)``
    in a class body."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            arguments = node.args
            positional = [*arguments.posonlyargs, *arguments.args]
            pairs = list(zip(positional[len(positional) - len(arguments.defaults) :], arguments.defaults, strict=True))
            pairs += [(a, d) for a, d in zip(arguments.kwonlyargs, arguments.kw_defaults, strict=True) if d is not None]
            found += [(argument.arg, _literal(default), default.lineno) for argument, default in pairs]
        elif isinstance(node, ast.ClassDef):
            for statement in node.body:
                if not (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)):
                    continue
                value = statement.value
                if isinstance(value, ast.Call) and getattr(value.func, "id", None) == "field":
                    value = next((k.value for k in value.keywords if k.arg == "default"), None)
                if value is not None:
                    found.append((statement.target.id, _literal(value), statement.lineno))
    return found


def test_the_default_finder_sees_parameters_keywords_and_fields():
    source = (
        "from dataclasses import dataclass, field\n"
        "def f(a, dt=1e-3, *, rtol=1e-6, atol=ATOL): pass\n"
        "g = lambda verify=True: verify\n"
        "@dataclass\nclass C:\n    dt: float = 0.001\n    rtol: float = field(default=1e-6)\n"
        "    n: int = field(default_factory=int)\n"
    )
    found = [(name, value, line) for name, value, line in literal_defaults(source) if value is not _NOT_LITERAL]
    assert sorted(found, key=str) == sorted(
        [("dt", 1e-3, 2), ("rtol", 1e-6, 2), ("verify", True, 3), ("dt", 0.001, 6), ("rtol", 1e-6, 7)], key=str
    )


def _option_defaults(options_class) -> dict[str, object]:
    """The literal defaults of the fields of ``options_class`` and of the options objects it holds (None, "not
    given", is no default value)."""
    import dataclasses

    defaults = {}
    for option in dataclasses.fields(options_class):
        if option.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(option.default_factory):
            defaults.update(_option_defaults(option.default_factory))
        elif option.default is not dataclasses.MISSING and option.default is not None:
            defaults[option.name] = option.default
    return defaults


def test_each_default_option_is_defined_once():
    """The default of each option of a solve (``dt``, ``rtol``, ``atol``, ``adaptive``, ``trust_analysis``,
    ``verify``) is written as a literal in one place, its options object: every other signature, the CLI and
    the documentation read it from there."""
    from servocon.routes.options import SolveOptions

    defaults = _option_defaults(SolveOptions)
    assert {"dt", "rtol", "atol", "adaptive", "trust_analysis", "verify"} <= set(defaults)
    places: dict[str, list[str]] = {name: [] for name in defaults}
    for path, _ in _modules().values():
        for name, value, line in literal_defaults(path.read_text(encoding="utf-8")):
            if name in defaults and type(value) is type(defaults[name]) and value == defaults[name]:
                places[name].append(f"{path.relative_to(PACKAGE.parent).as_posix()}:{line}")
    assert {name: where for name, where in places.items() if len(where) > 1} == {}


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
