"""The package's folders are its layers (README, "Layout"): no two modules import each other, even
through others, and a module imports only from its own folder and the layers below it, with
the two exceptions the README names. Imports are read from the source (every ``import`` and
``from ... import``, inside functions too), so a lazy import cannot hide a circle."""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "formation_np"

#: the layers, bottom first (README, "Layout"); a top-level module is its own name
LAYERS = [
    {"config", "cli", "blas_threads"},
    {"ml"},
    {"world"},
    {"learners"},
    {"training"},
    {"evaluation"},
    {"adapters"},
    {"book"},
    {"reproduce", "train", "evaluate", "study", "ablation", "bench", "vector", "pettingzoo",
     "__main__"},
]
#: importer -> what it may import against the order: the registries config checks names
#: against, and the learners' specs, which plug a learner into the layers above it
EXCEPTIONS = {
    "formation_np.config": {"formation_np.world.robots", "formation_np.world.rewards",
                            "formation_np.world.observation", "formation_np.learners"},
    "formation_np.learners.per_agent": {"*"},
    "formation_np.learners.shared": {"*"},
}


def module_name(path: Path, package: Path) -> str:
    parts = path.relative_to(package.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path = PACKAGE) -> dict:
    """module -> the package's modules it imports (a name imported from a package counts as
    its sub-module when there is one, else as the package)."""
    modules = {module_name(p, package): p for p in package.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in modules:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    targets.add(sub if sub in modules else node.module)
        graph[name] = targets - {name}
    return graph


def circles(graph: dict) -> list:
    """Every import circle found by a depth-first walk, each as [a, b, ..., a]."""
    found, state = [], {}

    def walk(m, path):
        state[m] = "open"
        path.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == "open":
                found.append(path[path.index(t):] + [t])
            elif t not in state:
                walk(t, path)
        path.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            walk(m, [])
    return found


def layer(module: str) -> int:
    first = module.split(".")[1] if "." in module else module
    for i, names in enumerate(LAYERS):
        if first in names:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS (README, 'Layout')")


def upward(graph: dict) -> list:
    """(importer, imported) pairs where a module imports a higher layer, the exceptions aside."""
    bad = []
    for m, targets in sorted(graph.items()):
        if m == "formation_np":
            continue
        allowed = EXCEPTIONS.get(m, set())
        for t in sorted(targets):
            if t != "formation_np" and layer(t) > layer(m) and "*" not in allowed and t not in allowed:
                bad.append((m, t))
    return bad


def test_no_two_modules_import_each_other():
    graph = import_graph()
    assert len(graph) > 50 and "formation_np.world.env" in graph["formation_np.learners.per_agent"]
    assert circles(graph) == []


def test_every_module_imports_its_own_layer_or_the_layers_below():
    assert upward(import_graph()) == []


def test_a_circle_and_an_upward_import_are_found(tmp_path):
    """The checks above can fail: a copy of the package with ml/nn.py importing the world (an
    upward import that closes a circle through world/env -> ... -> ml)."""
    import shutil
    copy = tmp_path / "formation_np"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("weights", "scenarios", "__pycache__"))
    nn = copy / "ml" / "nn.py"
    nn.write_text(nn.read_text() + "\n\ndef _late():\n    from formation_np.learners.maddpg import MADDPG\n")
    graph = import_graph(copy)
    assert ("formation_np.ml.nn", "formation_np.learners.maddpg") in upward(graph)
    assert any(c[0] == "formation_np.learners.maddpg" or "formation_np.ml.nn" in c for c in circles(graph))
