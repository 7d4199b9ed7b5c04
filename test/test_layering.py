"""Layering: the pure core imports no ROS, the packages depend on each other one way only (checked
through every import, transitively), and the controller process never loads the simulator."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
ROS = ("rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "trajectory_msgs", "diagnostic_msgs", "rosgraph_msgs",
       "rcl_interfaces", "builtin_interfaces", "par4_msgs.")
PACKAGES = ("par4_msgs_py", "par4_control", "par4_sim", "par4_can", "par4_tools")
# Which of our packages each may import: one direction, bottom (par4_msgs_py) to top (par4_tools).
ALLOWED = {
    "par4_msgs_py": {"par4_msgs_py"},
    "par4_control": {"par4_control", "par4_msgs_py"},
    "par4_sim": {"par4_sim", "par4_control", "par4_msgs_py"},
    "par4_can": {"par4_can", "par4_sim", "par4_control", "par4_msgs_py"},  # the plant finds it by name (wiring)
    "par4_tools": set(PACKAGES),
}


def imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def our_imports(path: Path, modules: set[str]) -> set[str]:
    """Every module of ours `path` imports anywhere in it (function-level imports too), resolved."""
    here = module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        for t in targets:
            while t and t not in modules:  # `from pkg import module` names a module; else the package
                t = t.rpartition(".")[0]
            if t:
                out.add(t)
    return out


def import_graph() -> dict[str, set[str]]:
    files = {module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    return {name: our_imports(path, set(files)) - {name} for name, path in files.items()}


def closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += graph.get(m, set())
    return seen


def test_core_modules_do_not_import_ros():
    core = sorted((REPO / "par4_control").glob("*.py")) + sorted((REPO / "par4_sim").glob("*.py")) + \
        sorted((REPO / "par4_can").glob("*.py"))
    assert len(core) > 10
    for path in core:
        bad = {n for n in imported(path) if n.startswith(ROS) or n == "par4_msgs"}
        assert not bad, f"{path.relative_to(REPO)} imports {sorted(bad)}"


@pytest.mark.parametrize("package", PACKAGES)
def test_packages_depend_on_each_other_one_way_only(package):
    """Through every chain of imports, a package reaches only the packages below it."""
    graph = import_graph()
    for module in sorted(m for m in graph if m.split(".")[0] == package):
        reached = {m.split(".")[0] for m in closure(graph, module)}
        assert reached <= ALLOWED[package], f"{module} reaches {sorted(reached - ALLOWED[package])}"


def test_the_controller_node_never_loads_the_simulator():
    """Its import closure (every import, transitively) holds no par4_sim module, and importing it
    in a fresh interpreter loads none."""
    graph = import_graph()
    assert not {m for m in closure(graph, "par4_control.nodes.controller_node") if m.startswith("par4_sim")}
    probe = ("import sys, par4_control.nodes.controller_node\n"
             "print(sorted(m for m in sys.modules if m.startswith('par4_sim')))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_the_integrator_uses_only_the_models_public_interface():
    """par4_sim.model's Integrator drives the model through its methods, never its private members."""
    tree = ast.parse((REPO / "par4_sim" / "model.py").read_text())
    private = [
        f"line {n.lineno}: {ast.unparse(n)}" for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")
        and not (isinstance(n.value, ast.Name) and n.value.id == "self")
    ]
    assert not private, private
