"""The `par4` command: run a node, start the graph, record, report, replay, run the experiment.

    par4 node <exe> [--ros-args ...]      one node, as `ros2 run par4 <exe>` would
    par4 compose plant,controller [--ros-args ...]   several nodes in one process (composition)
    par4 launch [--scenario F] [--controller C] [--mode M] [--bag DIR] [--namespace NS] [--params-overlay F]
    par4 param list|get|set NODE [NAME [VALUE]]
    par4 record --ros-args -p bag_path:=DIR
    par4 report BAG... [--out DIR]
    par4 identify BAG... [--out FILE]     friction, inertia scale, payload from bags (a params overlay)
    par4 play BAG [--rate R] [--loop] [--clock] [--prefix /ns | --allow-live]
    par4 bag info BAG                     topics, counts, duration, custom data, needs repair?
    par4 bag repair BAG                   make a killed recording readable again (in place)
    par4 experiment [--out DIR] [--cases 1,2,3] [--controllers pd,spd,spd_tde] [--jobs N]
                    [--params-overlay FILE] [--compose NODES]
    par4 enable [on|off] [--namespace NS] servo enable / e-stop at the drive bridge (/par4/enable)
    par4 calibrate [--out DIR] [--jobs 2]  fit the plant to the paper's PD rows, predict Tables 3-6
    par4 tune [--out DIR] [--jobs N]       search SPD-TDE / SPD gains with proven margins (an overlay)
"""

from __future__ import annotations

import importlib
import sys

from par4_msgs_py.wiring import EXECUTABLES

COMMANDS = {
    "launch": "par4_tools.launch:main",
    "param": "par4_tools.param:main",
    "record": "par4_tools.recorder_node:main",
    "report": "par4_tools.report:main",
    "identify": "par4_tools.identify:main",
    "play": "par4_tools.play:main",
    "bag": "par4_tools.bag_tool:main",
    "experiment": "par4_tools.experiment:main",
    "enable": "par4_tools.enable:main",
    "compose": "par4_tools.compose:main",
    "calibrate": "par4_tools.calibrate:main",
    "tune": "par4_tools.tune:main",
}


def _load(target: str):
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        print("executables:", ", ".join(EXECUTABLES))
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "node":
        if not rest or rest[0] not in EXECUTABLES:
            print(f"par4 node: name one of {', '.join(EXECUTABLES)}", file=sys.stderr)
            return 2
        # rclpy.init parses --ros-args from the whole argv, like `ros2 run`.
        return int(_load(EXECUTABLES[rest[0]])([rest[0], *rest[1:]]) or 0)
    if cmd == "record":
        return int(_load(COMMANDS[cmd])(["recorder", *rest]) or 0)
    if cmd not in COMMANDS:
        print(f"par4: unknown command {cmd!r}\n{__doc__}", file=sys.stderr)
        return 2
    return int(_load(COMMANDS[cmd])(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
