"""`par4 compose NODE,NODE... [--ros-args ...]`: several of the graph's nodes in one process (ROS 2
composition, for Python nodes): one context and participant, so Fast DDS hands their messages
over in-process, and one executor spinning them all. Each node keeps its own name, parameters
(its section of the params files) and behaviour; the process ends on SIGINT/SIGTERM, commanding
torque off first (every actuator node's safe_stop). The nodes that may be composed are
par4_msgs_py.wiring.NODE_CLASSES (not the recorder, which runs its own loop). The trajectory
generator ends its process when its path is done: the nodes composed with it then stop as on a
SIGINT, torque off first, and the process exits with the generator's status.

    par4 compose plant,controller --ros-args --params-file config/par4.yaml -p clock_mode:=lockstep

(`-p` applies to every node of the process; per-node values go in a params file under the node's
name, as `par4 launch --compose` writes them.)
"""

from __future__ import annotations

import importlib
import sys

from par4_msgs_py.runtime import end_process, run_nodes
from par4_msgs_py.wiring import NODE_CLASSES


def node_factory(name: str):
    module, _, cls = NODE_CLASSES[name].partition(":")
    return getattr(importlib.import_module(module), cls)


def parse(names: str) -> list[str]:
    """'plant,controller' -> ['plant', 'controller']; ValueError names what cannot be composed."""
    out = [n.strip() for n in names.split(",") if n.strip()]
    bad = [n for n in out if n not in NODE_CLASSES]
    if not out or bad or len(set(out)) != len(out):
        raise ValueError(f"compose: give distinct nodes among {', '.join(NODE_CLASSES)}"
                         + (f" (not {', '.join(bad)})" if bad else ""))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    try:
        names = parse(argv[0])
    except ValueError as exc:
        print(f"[par4 compose] {exc}", file=sys.stderr)
        return 2
    return run_nodes([node_factory(n) for n in names], ["par4_compose", *argv[1:]])


if __name__ == "__main__":
    end_process(main())
