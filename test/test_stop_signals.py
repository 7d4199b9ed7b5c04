"""runtime.stop_on_signals once a stop was asked for: a repeated SIGINT (a terminal's Ctrl-C plus
the one `ros2 launch` forwards) never kills the node on its way out, and SIGTERM, launch's
escalation for a node that does not stop, ends it at once even while it is busy."""

from __future__ import annotations

import signal
import subprocess
import sys

PRELUDE = "import os, signal, time\nfrom par4_msgs_py.runtime import stop_on_signals\n"


def _run(body: str, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PRELUDE + body], env=env, capture_output=True, text=True,
                          timeout=60)


def test_a_second_sigint_while_stopping_is_ignored(ros_env):
    proc = _run("with stop_on_signals() as stop:\n"
                "    os.kill(os.getpid(), signal.SIGINT)\n"
                "    assert stop == [signal.SIGINT]\n"
                "os.kill(os.getpid(), signal.SIGINT)  # after the spin: the node is being destroyed\n"
                "time.sleep(0.2)\n"
                "print('stopped cleanly')\n", ros_env)
    assert proc.returncode == 0 and "stopped cleanly" in proc.stdout, proc.stderr


def test_sigterm_after_a_stop_request_ends_the_process_at_once(ros_env):
    proc = _run("with stop_on_signals() as stop:\n"
                "    os.kill(os.getpid(), signal.SIGINT)\n"
                "    os.kill(os.getpid(), signal.SIGTERM)\n"
                "    time.sleep(30)  # a node stuck on its way out\n"
                "print('outlived SIGTERM')\n", ros_env)
    assert proc.returncode == -signal.SIGTERM, (proc.returncode, proc.stdout, proc.stderr)


def test_a_node_killed_by_sigterm_on_its_way_out_says_where_it_hung(ros_env):
    """The escalation's SIGTERM writes the stuck process's Python stacks to stderr (the node's log,
    which the launcher shows) before it ends it, still with -15. The SIGTERM comes from outside, as
    launch's does: a thread of the node's own that sent it and then ended would race the stack dump
    (faulthandler walks every thread's state from the signal handler; one torn down meanwhile ended
    a run with -11, once in a clean-clone suite)."""
    proc = subprocess.Popen([sys.executable, "-c", PRELUDE + (
        "def hung_in_destroy_node():\n"
        "    print('hanging', flush=True)\n"
        "    time.sleep(30)\n"
        "with stop_on_signals() as stop:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "hung_in_destroy_node()\n"
        "print('outlived SIGTERM')\n")], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "hanging"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGTERM, (proc.returncode, out, err)
    assert "hung_in_destroy_node" in err and "outlived" not in out, err


def test_without_a_signal_the_previous_handlers_come_back(ros_env):
    # The handler in force before, whatever it was: a test run as a background job inherits
    # SIGINT ignored, not Python's default_int_handler.
    proc = _run("before = signal.getsignal(signal.SIGINT)\n"
                "with stop_on_signals():\n"
                "    assert signal.getsignal(signal.SIGINT) is not before\n"
                "assert signal.getsignal(signal.SIGINT) is before\n"
                "print('restored')\n", ros_env)
    assert proc.returncode == 0 and "restored" in proc.stdout, proc.stderr
