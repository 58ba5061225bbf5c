"""The package layout: subpackages by role, imported in one direction only, no import circles,
no long functions, and the public names of ``import polyformation as pf`` in place."""

import ast
import pathlib

import polyformation as pf

ROOT = pathlib.Path(pf.__file__).parent
#: Each layer may import from itself and the layers before it, never from a later one.
LAYERS = [("errors", "defaults", "_version", "interrupts"), ("model",), ("io",), ("viz",),
          ("robot",), ("sim",), ("runtime",), ("studies",), ("cli", "__init__", "__main__")]
#: Middleware, radios and physics engines: only ``runtime`` (and the command on top) may
#: import them; the mathematics, the robot program and the simulation never do.
OUTSIDE_WORLD = ("zenoh", "msgspec", "cflib", "crazyflow", "mujoco", "jax", "socket",
                 "subprocess")
LONGEST_FUNCTION = 80


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: pathlib.Path):
    """Every module of the package that ``path`` imports, at any depth of its code."""
    name = _module_name(path)
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    if name == "__init__":
        package = []
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
            mod = base + (node.module.split(".") if node.module else [])
            if node.module is None:  # from . import a, b
                for alias in node.names:
                    yield ".".join(mod + [alias.name])
            else:
                yield ".".join(mod)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("polyformation"):
            yield node.module.split(".", 1)[1] if "." in node.module else "__init__"


def _graph():
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        deps = set()
        for dep in _imports(path):
            while dep and dep not in files:  # a name imported from a package's __init__
                dep = dep.rpartition(".")[0]
            if dep and dep != name:
                deps.add(dep)
        graph[name] = deps
    return graph


def _layer(module: str) -> int:
    top = module.split(".")[0]
    return next(i for i, names in enumerate(LAYERS) if top in names)


def test_every_module_sits_in_a_layer_and_imports_only_downwards():
    bad = []
    for mod, deps in _graph().items():
        for dep in deps:
            if _layer(dep) > _layer(mod):
                bad.append(f"{mod} imports {dep}")
    assert not bad, bad


def _external_imports(path: pathlib.Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


def test_simulation_imports_no_middleware_radio_or_physics():
    bad = []
    for path in ROOT.rglob("*.py"):
        name = _module_name(path)
        if _layer(name) >= _layer("runtime"):
            continue
        bad += [f"{name} imports {dep}" for dep in _external_imports(path)
                if dep in OUTSIDE_WORLD]
    assert not bad, bad
    runtime = {dep for path in (ROOT / "runtime").rglob("*.py") for dep in _external_imports(path)}
    assert {"zenoh", "msgspec", "cflib", "crazyflow"} <= runtime  # the checker sees them


def test_no_import_circles():
    graph = _graph()
    state = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles


def test_the_checker_sees_a_circle():
    graph = _graph()
    assert "model.ring" in graph["model.shapes"]  # the graph is real, so an edge back is seen
    assert _layer("sim.mission") > _layer("robot.program") > _layer("model.laws")


def test_no_function_is_longer_than_about_80_lines():
    long = []
    for path in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > LONGEST_FUNCTION:
                    long.append(f"{_module_name(path)}.{node.name}: {length} lines")
    assert not long, long


#: The size a module should stay under (lines), and the command's modules' (each of them).
LONGEST_MODULE, LONGEST_COMMAND_MODULE = 600, 500
#: Modules over that size, each with the most lines it may have (a ratchet, only ever
#: lowered; every module is within the size now, so none is listed).
OVERSIZED: dict = {}


def test_modules_stay_small_and_the_oversized_do_not_grow():
    too_long = []
    for path in ROOT.rglob("*.py"):
        name = _module_name(path)
        limit = LONGEST_COMMAND_MODULE if name.split(".")[0] == "cli" else LONGEST_MODULE
        limit = OVERSIZED.get(name, limit)
        size = len(path.read_text().splitlines())
        if size > limit:
            too_long.append(f"{name}: {size} lines (at most {limit})")
    assert not too_long, too_long
    assert not (ROOT / "cli.py").exists()  # the command is a package of small modules
    for name in OVERSIZED:  # an entry for a module that is gone or small again goes too
        path = ROOT / (name.replace(".", "/") + ".py")
        assert len(path.read_text().splitlines()) > LONGEST_MODULE, name


def test_public_names_keep_working():
    for name in pf.__all__:
        assert hasattr(pf, name), name
    assert pf.run is pf.run_scenario and pf.load is pf.load_run
    for sub in ("model", "robot", "sim", "io", "viz", "studies"):
        assert (ROOT / sub / "__init__.py").read_text().startswith('"""'), sub


def test_the_all_extra_installs_every_optional_part():
    import sys

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    project = pathlib.Path(__file__).parent.parent / "pyproject.toml"
    extras = tomllib.loads(project.read_text())["project"]["optional-dependencies"]
    parts = {d for name, deps in extras.items() if name not in ("all", "test") for d in deps}
    assert parts and parts <= set(extras["all"])
