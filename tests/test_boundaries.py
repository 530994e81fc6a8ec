"""The project's import boundaries, read from the source (an AST walk, nothing imported).

* A service (``services/<own>/``) imports ``common/`` and itself only; the one exception is the
  simulator used as a library, through ``services/sim/api.py`` (``services.sim.api``, or
  ``from services.sim import api``), never the simulator's other modules.
* ``common/`` imports no ``services`` module: no import statement names one, and no
  ``importlib.import_module`` / ``__import__`` call with a literal names one. A module name
  computed at run time is imported only by the dispatchers that read it from data:
  ``common/cli.py`` (the ``module:function`` targets of ``common/registry.py``) and
  ``common/training.py`` (``veg train <service>`` and the model class a model file names).
  ``common/registry.py`` holds those names as strings and ``common/launcher.py`` runs
  ``python -m <module>`` in a child process; neither imports them.
* No import cycle among the modules of ``services/`` and ``common/``.

Every import counts: at module level, inside a function or under ``if TYPE_CHECKING``, absolute
or relative (resolved against the file's package), and a call of ``importlib.import_module`` or
``__import__`` with a literal string. An import hidden inside a function is still a dependency.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.unit

ALLOWED_SIM = "services.sim.api"  # the simulator as a library: the one module of a service others may import
DISPATCHERS = ("common/cli.py", "common/training.py")  # import modules by names read from data (registry, argv, model files)


@dataclass(frozen=True)
class Imp:
    """One import in ``file`` (path relative to the root) at ``line``: the module named, or ``None``
    for an import whose name is computed at run time."""

    file: str
    line: int
    module: str | None

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: imports {self.module or '<a module named at run time>'}"


def module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(root: Path, name: str) -> bool:
    p = root.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _dynamic_call(node: ast.Call) -> bool:
    f = node.func
    return (isinstance(f, ast.Attribute) and f.attr == "import_module") or (isinstance(f, ast.Name) and f.id in ("__import__", "import_module"))


def imports_of(root: Path, path: Path) -> list[Imp]:
    """Every import of the file ``path`` (see the module docstring), names resolved to absolute modules.
    ``from pkg import x`` names ``pkg.x`` where that is a module under ``root``, else ``pkg``."""
    rel = path.relative_to(root).as_posix()
    own = module_name(root, path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    out: list[Imp] = []
    for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
        if isinstance(node, ast.Import):
            out += [Imp(rel, node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}" if mod else a.name
                out.append(Imp(rel, node.lineno, sub if a.name != "*" and _is_module(root, sub) else mod))
        elif isinstance(node, ast.Call) and _dynamic_call(node) and node.args:
            arg = node.args[0]
            literal = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
            out.append(Imp(rel, node.lineno, arg.value if literal else None))
    return sorted(set(out), key=lambda i: (i.line, i.module or ""))  # `from m import a, b`: one import of m


def sources(root: Path) -> list[Path]:
    return sorted(p for top in ("services", "common") if (root / top).is_dir() for p in (root / top).rglob("*.py"))


def boundary_violations(root: Path) -> list[str]:
    """``file:line: ...`` for each import across the boundaries (module docstring) in ``root``."""
    bad = []
    for path in sources(root):
        rel = path.relative_to(root)
        top = rel.parts[0]
        own = rel.parts[1] if top == "services" and len(rel.parts) > 2 else None
        for imp in imports_of(root, path):
            m = imp.module
            if top == "common":
                if m is None and rel.as_posix() not in DISPATCHERS:
                    bad.append(f"{imp}: only {' and '.join(DISPATCHERS)} import a module named at run time")
                elif m is not None and (m == "services" or m.startswith("services.")):
                    bad.append(f"{imp}: common/ imports no service")
                continue
            if m is None:
                bad.append(f"{imp}: a service imports modules by name only where this test can read the name")
                continue
            parts = m.split(".")
            if parts[0] != "services" or m == ALLOWED_SIM or m.startswith(ALLOWED_SIM + "."):
                continue
            if len(parts) == 1 or parts[1] != own:
                bad.append(f"{imp}: a service imports common/ and itself only (the simulator through {ALLOWED_SIM})")
    return bad


def import_graph(root: Path) -> dict[str, dict[str, Imp]]:
    """module -> {imported module of services/ or common/ -> the first import of it}."""
    graph: dict[str, dict[str, Imp]] = {}
    for path in sources(root):
        edges = graph.setdefault(module_name(root, path), {})
        for imp in imports_of(root, path):
            if imp.module and imp.module.split(".")[0] in ("services", "common") and _is_module(root, imp.module):
                edges.setdefault(imp.module, imp)
    return graph


def import_cycles(root: Path) -> list[list[Imp]]:
    """Each import cycle of ``root``'s modules once, as the chain of imports that closes it."""
    graph = import_graph(root)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, {}):
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    cycles = []
    for comp in components:  # one chain per component: the shortest way from its first module back to itself
        members, start = set(comp), comp[0]
        prev: dict[str, str] = {}
        frontier, seen = [start], {start}
        end = None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        end = v
                        break
                    if w in members and w not in seen:
                        seen.add(w)
                        prev[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        path = [end]
        while path[-1] != start:
            path.append(prev[path[-1]])
        path.reverse()
        cycles.append([graph[a][b] for a, b in zip(path, path[1:] + [start])])
    return cycles


def chain(cycle: list[Imp]) -> str:
    return " -> ".join(str(i) for i in cycle)


# --------------------------------------------------------------------------- the project


@pytest.mark.slow
def test_services_import_common_and_themselves_only_and_common_imports_no_service():
    bad = boundary_violations(ROOT)
    assert not bad, "imports across the boundaries:\n" + "\n".join(bad)


@pytest.mark.slow
def test_no_import_cycle_among_services_and_common():
    cycles = import_cycles(ROOT)
    assert not cycles, "import cycles:\n" + "\n".join(chain(c) for c in cycles)


@pytest.mark.slow
def test_the_walk_sees_the_project_imports_it_must():
    # Pins the walk on this tree: function-level imports, the one allowed sim import and common's
    # dispatchers by name are all seen (a walk that missed them would pass vacuously; relative
    # imports: the made-up trees below).
    objects_locate = {i.module for i in imports_of(ROOT, ROOT / "services/objects/locate.py")}
    assert {"services.objects.node", ALLOWED_SIM} <= objects_locate  # both inside perceived_start
    assert None in {i.module for i in imports_of(ROOT, ROOT / "common/training.py")}  # veg train <service>
    assert None in {i.module for i in imports_of(ROOT, ROOT / "common/cli.py")}  # the registry's targets
    graph = import_graph(ROOT)
    assert "common.keys" in graph["services.camera.__main__"] and ALLOWED_SIM in graph["services.hands.data"]
    assert "common.frame_sources" in graph["services.camera.node"]


# --------------------------------------------------------------------------- the checker, on made-up trees


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for d in ("services", "common"):
        (root / d).mkdir(exist_ok=True)
        (root / d / "__init__.py").touch()
    return root


CLEAN = {
    "services/a/__init__.py": "",
    "services/a/node.py": "from common import keys\nfrom . import util\nfrom services.sim.api import SimNode\n",
    "services/a/util.py": "import numpy\n",
    "services/sim/__init__.py": "",
    "services/sim/api.py": "from services.sim.node import SimNode\n",
    "services/sim/node.py": "SimNode = object\n",
    "common/keys.py": "",
    "common/cli.py": "import importlib\n\ndef main(target):\n    return importlib.import_module(target)\n",
}


def test_a_clean_tree_passes(tmp_path):
    root = _tree(tmp_path, CLEAN)
    assert boundary_violations(root) == []
    assert import_cycles(root) == []


def test_a_function_level_import_of_another_service_is_caught(tmp_path):
    root = _tree(tmp_path, {**CLEAN, "services/a/train.py": (
        "import numpy\n\n\ndef train():\n    if True:\n        from services.b.model import Net\n    return Net\n"),
        "services/b/__init__.py": "", "services/b/model.py": "Net = 1\n"})
    bad = boundary_violations(root)
    assert len(bad) == 1 and bad[0].startswith("services/a/train.py:6: imports services.b.model"), bad


def test_relative_sim_internals_and_hidden_imports_are_caught(tmp_path):
    root = _tree(tmp_path, {**CLEAN,
                            "services/a/rel.py": "from ..sim import node\nfrom ..sim import api\n",
                            "services/a/deep.py": "from services.sim.node import SimNode\nimport services.sim.api\n",
                            "services/a/hidden.py": "import importlib\n\ndef f():\n    return importlib.import_module('services.sim.node')\n",
                            "common/helper.py": "def f(n):\n    import importlib\n    return importlib.import_module(n)\n",
                            "common/bad.py": "def f():\n    from services.a import node\n"})
    bad = sorted(boundary_violations(root))
    assert [b.split(": ")[0] for b in bad] == ["common/bad.py:2", "common/helper.py:3", "services/a/deep.py:1",
                                               "services/a/hidden.py:4", "services/a/rel.py:1"], bad
    assert "services.a.node" in bad[0] and "services.sim.node" in bad[4]


def test_a_cycle_is_reported_as_a_chain(tmp_path):
    root = _tree(tmp_path, {**CLEAN,
                            "common/x.py": "from common import y\n",
                            "common/y.py": "def f():\n    import common.z\n",
                            "common/z.py": "from .x import thing\n"})
    cycles = import_cycles(root)
    assert len(cycles) == 1, cycles
    assert chain(cycles[0]) == ("common/x.py:1: imports common.y -> common/y.py:2: imports common.z -> "
                                "common/z.py:1: imports common.x")
