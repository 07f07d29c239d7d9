"""Project rules that a parser can check."""
import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"bpy", "mathutils", "bpy_extras", "bmesh", "addon_utils"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node, a.name, 0
        elif isinstance(node, ast.ImportFrom):
            yield node, node.module or "", node.level


def test_core_never_imports_blender():
    for path in sorted((ROOT / "core").rglob("*.py")):
        for node, name, level in _imports(path):
            assert level > 0 or name.split(".")[0] not in FORBIDDEN, f"{path.name}:{node.lineno} imports {name}"


def test_package_imports_are_relative():
    """The same files must work as bl_ext.<repo>.<id> and as the pip package `mocap`."""
    files = [ROOT / "__init__.py", ROOT / "cli.py", *sorted((ROOT / "core").rglob("*.py")),
             *sorted((ROOT / "addon").glob("**/*.py"))]
    for path in files:
        for node, name, level in _imports(path):
            top = name.split(".")[0]
            assert level > 0 or top not in {"mocap", "core", "addon", "cli"}, \
                f"{path.relative_to(ROOT)}:{node.lineno} imports {name} absolutely"


def test_manifest_and_pyproject_agree():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert manifest["version"] == project["version"]
    assert manifest["blender_version_min"] >= "4.2.0"
    assert len(manifest["tagline"]) <= 64 and manifest["tagline"][-1].isalnum()
    deps = {d.split("==")[0]: d.split("==")[1] for d in project["dependencies"]}
    assert deps["numpy"].startswith("1.26")  # what bpy 5.0.x needs
    assert deps["opencv-python-headless"] == "4.11.0.86"  # the last release for numpy 1.x


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert "make demo" in readme and "make test" in readme
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def _core_import_graph():
    """core module -> the core modules it imports (at the top or inside a function), by
    the relative imports the package uses (test_package_imports_are_relative)."""
    core = ROOT / "core"
    mods = {}
    for p in core.rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    graph = {}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        out = set()
        for node, name, level in _imports(p):
            if not level:
                continue
            base = pkg.split(".")[: len(pkg.split(".")) - (level - 1)]
            target = ".".join(base + ([name] if name else []))
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.add(sub if sub in mods else target)
        # a package's __init__ may import its own plug-ins
        graph[m] = {t for t in out if t in mods and not (p.name == "__init__.py" and t.startswith(m + "."))}
    return mods, graph


def _cycle(graph):
    state, stack = {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if not state.get(v) and (c := visit(v)):
                return c
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if not state.get(u) and (c := visit(u)):
            return c
    return None


def test_core_has_no_import_circle_between_modules_or_packages():
    mods, graph = _core_import_graph()
    assert len(mods) > 40 and graph["core.run.run"], "the graph must see the package's imports"
    assert _cycle(graph) is None, f"import circle: {' -> '.join(_cycle(graph))}"
    packages = {}
    for m, targets in graph.items():
        top = ".".join(m.split(".")[:2])
        packages.setdefault(top, set()).update(".".join(t.split(".")[:2]) for t in targets
                                               if ".".join(t.split(".")[:2]) != top)
    assert _cycle(packages) is None, f"packages import in a circle: {' -> '.join(_cycle(packages))}"
    # the bottom of the house points at nothing above it
    assert packages["core.io"] <= {"core.errors"}
    assert "core.run" not in set().union(*(v for k, v in packages.items() if k != "core.run"))


def test_core_modules_are_short_and_packages_say_what_they_do():
    for p in sorted((ROOT / "core").rglob("*.py")):
        n = len(p.read_text().splitlines())
        assert n <= 1000, f"{p.relative_to(ROOT)} has {n} lines (at most 1,000)"
        if p.name == "__init__.py" and p.parent != ROOT / "core":
            assert ast.get_docstring(ast.parse(p.read_text())), f"{p.relative_to(ROOT)} needs a docstring"
    for p in sorted((ROOT / "core" / "acquisition").glob("*.py")):
        assert len(p.read_text().splitlines()) <= 800, f"{p.relative_to(ROOT)}: acquisition's parts stay under ~800"
