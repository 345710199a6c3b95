"""The package's one-way layering (docs/architecture.md), checked from the source, and
the lazy facades it allows: cheap package imports and a command line whose --help
imports neither torch nor torch_geometric."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "org_pyg"

#: Top-level part of a module name → its layer (private helpers ``_*`` are layer 0).
LAYERS = {"geometry": 0, "nn": 1, "data": 1, "detect": 1, "pose": 2, "eval": 3, "train": 4,
          "experiments": 5, "cli": 5}


def layer_of(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:  # the facade org_pyg/__init__.py may re-export anything
        return 99
    top = parts[1]
    return 0 if top.startswith("_") else LAYERS[top]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_of(path: Path) -> str:
    """The package a module's relative imports start from."""
    name = module_name(path)
    return name if path.name == "__init__.py" else name.rsplit(".", 1)[0]


def from_target(node: ast.ImportFrom, package: str) -> str:
    """The absolute module of ``from <target> import ...`` written in ``package``."""
    if not node.level:
        return node.module or ""
    base = package.split(".")[:len(package.split(".")) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(path: Path):
    """``(imported org_pyg module, line)`` of every import in the file, at the top or
    inside a function."""
    package = package_of(path)
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            target = from_target(node, package)
            if target == "org_pyg":  # from org_pyg import x: x is the module
                for alias in node.names:
                    yield f"org_pyg.{alias.name}", node.lineno
            elif target.startswith("org_pyg."):
                yield target, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("org_pyg."):
                    yield alias.name, node.lineno
    for node in ast.walk(ast.parse(path.read_text())):  # importlib.import_module("org_pyg.x")
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value.startswith("org_pyg.") and " " not in node.value \
                and node.value.split(".")[1] in {**LAYERS, "_": 0}:
            yield node.value, node.lineno


def test_every_module_imports_only_its_layer_or_lower():
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 40
    violations = []
    for path in files:
        own = layer_of(module_name(path))
        for target, line in imports_of(path):
            if layer_of(target) > own:
                violations.append(f"{path.relative_to(PACKAGE.parent)}:{line} "
                                  f"(layer {own}) imports {target} (layer {layer_of(target)})")
    assert not violations, "\n".join(violations)


def test_the_layer_check_sees_violations(tmp_path):
    """The check itself: a lower layer importing a higher one is found, at the top or
    inside a function, absolute or relative."""
    bad = PACKAGE / "data" / "_layer_probe.py"
    bad.write_text("from ..train import config\n\ndef f():\n    import org_pyg.eval.metrics\n")
    try:
        found = [t for t, _ in imports_of(bad) if layer_of(t) > layer_of("org_pyg.data")]
    finally:
        bad.unlink()
    assert found == ["org_pyg.train", "org_pyg.eval.metrics"]


def loaded_after(code: str) -> set:
    """Modules in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint('\\n'.join(sys.modules))"],
                         capture_output=True, text=True, check=True).stdout
    return set(out.split())


HEAVY = ("torchvision", "org_pyg.pose.models", "org_pyg.train", "org_pyg.experiments")


@pytest.mark.parametrize("module", ["org_pyg", "org_pyg.nn", "org_pyg.data",
                                    "org_pyg.eval.metrics", "org_pyg.geometry",
                                    "org_pyg.data.datasets"])
def test_package_imports_are_lazy(module):
    loaded = loaded_after(f"import {module}")
    assert module in loaded
    assert not [m for m in HEAVY if m in loaded], sorted(m for m in HEAVY if m in loaded)


def test_the_package_facade_imports_no_torch():
    loaded = loaded_after("import org_pyg; org_pyg.__version__")
    assert "torch" not in loaded and "torch_geometric" not in loaded


def test_lazy_names_resolve():
    import org_pyg
    from org_pyg import data, eval as evaluation, pose

    assert pose.ORGPoseNet.__name__ == "ORGPoseNet" and data.KeepRatio.__module__.endswith(
        "transforms")
    assert evaluation.summarize is evaluation.metrics.summarize
    assert evaluation.read_rio10_poses is evaluation.rio10_format.read_poses  # an alias
    assert "ORGOnly" in dir(pose) and "nn" in dir(org_pyg)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        pose.nope


def test_help_imports_neither_torch_nor_pyg():
    from org_pyg.cli import COMMANDS

    code = ("import contextlib, io\nfrom org_pyg.cli import build_parser\np = build_parser()\n"
            f"for argv in [['--help']] + [[c, '--help'] for c in {list(COMMANDS)!r}]:\n"
            "    with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            "        try:\n            p.parse_args(argv)\n        except SystemExit:\n"
            "            pass\n"
            "    assert 'usage: org-pyg' in out.getvalue(), argv\n")
    loaded = loaded_after(code)
    assert "org_pyg.cli" in loaded
    assert "torch" not in loaded and "torch_geometric" not in loaded


def top_level_imports_of(path: Path):
    """The org_pyg modules ``path`` imports when it is imported: statements of the
    module body (also inside ``if`` / ``try``), not those deferred into functions;
    ``from package import name`` counts as importing the submodule ``name`` where
    there is one, else the package."""
    tree = ast.parse(path.read_text(), str(path))
    deferred = {id(n) for f in ast.walk(tree)
                if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                for n in ast.walk(f)}
    package = package_of(path)
    modules = {module_name(p) for p in PACKAGE.rglob("*.py")}
    out = set()
    for node in ast.walk(tree):
        if id(node) in deferred:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("org_pyg")}
        elif isinstance(node, ast.ImportFrom):
            target = from_target(node, package)
            if target.split(".")[0] != "org_pyg":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.add(sub if sub in modules else target)
    return out


def import_cycles():
    """Cycles of top-level imports among the package's modules (a module importing a
    package depends on its ``__init__``)."""
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        graph[module_name(path)] = set()
    for path in PACKAGE.rglob("*.py"):
        for target in top_level_imports_of(path):
            while target not in graph and "." in target:  # a name inside a module
                target = target.rsplit(".", 1)[0]
            if target in graph and target != module_name(path):
                graph[module_name(path)].add(target)
    cycles, state = [], {}

    def visit(node, stack):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return cycles


def test_no_import_cycles_within_a_layer():
    cycles = [c for c in import_cycles() if len({layer_of(m) for m in c}) == 1]
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_the_cycle_check_sees_a_cycle():
    a, b = PACKAGE / "data" / "_cycle_a.py", PACKAGE / "data" / "_cycle_b.py"
    a.write_text("from . import _cycle_b\n\ndef f():\n    pass\n")
    b.write_text("from ._cycle_a import f\n")
    try:
        found = import_cycles()
    finally:
        a.unlink()
        b.unlink()
    assert ["org_pyg.data._cycle_a", "org_pyg.data._cycle_b", "org_pyg.data._cycle_a"] in found


def test_one_facade_mechanism_and_no_name_that_is_also_a_submodule():
    from org_pyg._lazy import attach

    with pytest.raises(ValueError, match="both a submodule and a name"):
        attach("org_pyg.x", ("evaluate",), {"evaluate": "evaluate"})
    hand_written = [p.relative_to(PACKAGE.parent) for p in PACKAGE.rglob("*.py")
                    if p.name != "_lazy.py" and "def __getattr__" in p.read_text()]
    assert not hand_written, f"facades not made with org_pyg._lazy.attach: {hand_written}"
    code = ("import org_pyg.experiments as e, types\n"
            "first = e.evaluate\n"
            "import org_pyg.experiments.evaluate\n"
            "assert isinstance(first, types.ModuleType) and e.evaluate is first\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
