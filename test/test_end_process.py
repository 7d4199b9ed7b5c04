"""runtime.end_process: a node's process ends with its status, its exit handlers run and its streams
flushed, its participant deleted (no shared memory left behind), without the interpreter's
teardown (in which Fast DDS sleeps 100 ms); a non-daemon thread still running gets the ordinary
exit. bench/bench_exit.py prints what it saves."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

from nodeproc import start_node, stop_node

from par4_msgs_py import runtime
from par4_msgs_py.wiring import EXECUTABLES

REPO = Path(__file__).resolve().parent.parent
SEGMENT = re.compile(r"/dev/shm/(fastrtps_[0-9a-f]{16})$")  # a participant's own segment

SCRIPT = """
import atexit, os, sys, threading, time
from par4_msgs_py.runtime import end_process

# Called by the interpreter's teardown (threading._shutdown), before the exit handlers.
threading._register_atexit(lambda: os.write(2, b"teardown\\n"))
atexit.register(lambda: open(sys.argv[1], "a").write("exit handler\\n"))
if sys.argv[2] == "thread":
    threading.Thread(target=lambda: (time.sleep(0.2), open(sys.argv[1], "a").write("thread\\n"))).start()
sys.stdout.write("buffered, no newline")
end_process(3)
"""


def _run(tmp_path: Path, mode: str) -> tuple[subprocess.CompletedProcess, str]:
    marker = tmp_path / "marker"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(marker), mode], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    return proc, marker.read_text() if marker.exists() else ""


def test_the_process_ends_with_its_status_handlers_run_and_streams_flushed_without_the_teardown(tmp_path):
    proc, marker = _run(tmp_path, "plain")
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == "buffered, no newline"
    assert marker == "exit handler\n"  # coverage and logging save in such handlers
    assert "teardown" not in proc.stderr


def test_a_running_non_daemon_thread_gets_the_ordinary_exit_which_waits_for_it(tmp_path):
    proc, marker = _run(tmp_path, "thread")
    assert proc.returncode == 3, proc.stderr
    assert marker.splitlines() == ["thread", "exit handler"]
    assert "teardown" in proc.stderr


NODE_SCRIPT = """
import os, sys, threading
import rclpy
from rclpy.node import Node
from par4_msgs_py.runtime import end_process, run_node

threading._register_atexit(lambda: os.write(2, b"teardown\\n"))  # the interpreter's teardown
helpers = []

class Quick(Node):
    def __init__(self):
        super().__init__("end_process_probe")
        if sys.argv[1] == "undestroyed":  # a helper node nobody destroys holds the context
            helpers.append(Node("end_process_helper", context=self.context))
        self.create_timer(0.2, rclpy.try_shutdown)

end_process(run_node(Quick, ["end_process_probe"]))
"""


def test_a_node_process_ends_here_once_its_participant_is_deleted_and_only_then(ros_env):
    """After run_node the participant is deleted (no Fast DDS thread of it left) and the process
    skips the teardown; with a node left undestroyed, which keeps the participant alive, the
    process takes the ordinary exit, whose teardown deletes it (a participant skipped would stay
    in the other nodes' graph until its lease ran out)."""
    for mode, teardown in (("destroyed", False), ("undestroyed", True)):
        proc = subprocess.run([sys.executable, "-c", NODE_SCRIPT, mode], capture_output=True, text=True,
                              timeout=60, cwd=REPO, env=ros_env)
        assert proc.returncode == 0, proc.stderr
        assert ("teardown" in proc.stderr) is teardown, (mode, proc.stderr)


def test_every_node_module_ends_its_process_through_end_process():
    """`python -m <node>` (par4 launch, par4 experiment) and `par4 compose` end through it."""
    modules = [t.partition(":")[0] for exe, t in EXECUTABLES.items() if exe != "cell_emulator"]
    for module in [*modules, "par4_tools.compose"]:
        text = (REPO / (module.replace(".", "/") + ".py")).read_text()
        assert text.rstrip().endswith('if __name__ == "__main__":\n    end_process(main())'), module


def test_a_node_on_sim_time_leaves_no_shared_memory_behind(ros_env):
    """The trajectory generator on sim time (its polled /clock reader on a helper node) over Fast
    DDS's shared memory, as in a lockstep run: once it has ended, the segment its participant
    mapped is gone, whichever exit it took. (A process that skipped the teardown with its
    participant alive left one such file of 0.5 MB per run: the helper node, never destroyed, held
    it in the lockstep graph.)"""
    env = dict(ros_env, **{runtime.SHARED_MEMORY: "1"})
    # A participant maps its peers' segments too (this process's, if a test before left one): the
    # node's own is one that was not there before it started.
    before = {p.name for p in Path("/dev/shm").iterdir()}
    proc = start_node("par4_control.nodes.trajectory_node", env, "use_sim_time:=true")
    try:
        segments: set[str] = set()
        deadline = time.monotonic() + 60
        while not segments and time.monotonic() < deadline and proc.poll() is None:
            maps = Path(f"/proc/{proc.pid}/maps").read_text(errors="replace")
            segments = {m.group(1) for line in maps.splitlines() if (m := SEGMENT.search(line.strip()))} - before
            time.sleep(0.1)
        assert segments, "the node mapped no shared-memory segment of its own"
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    left = [s for s in segments if Path("/dev/shm", s).exists()]
    assert not left, f"left in /dev/shm: {left}\n{out}"
