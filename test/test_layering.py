"""Pure core, thin nodes: the core modules import neither rclpy nor ROS message packages."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ROS = ("rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "trajectory_msgs", "diagnostic_msgs", "rosgraph_msgs",
       "rcl_interfaces", "builtin_interfaces", "par4_msgs.")


def imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_core_modules_do_not_import_ros():
    core = sorted((REPO / "par4_control").glob("*.py")) + sorted((REPO / "par4_sim").glob("*.py"))
    assert len(core) > 10
    for path in core:
        bad = {n for n in imported(path) if n.startswith(ROS) or n == "par4_msgs"}
        assert not bad, f"{path.relative_to(REPO)} imports {sorted(bad)}"
