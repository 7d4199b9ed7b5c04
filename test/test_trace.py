"""par4_msgs_py.trace: off unless asked for; when on, one row per event with the message info."""

from __future__ import annotations

import re

import numpy as np

from par4_msgs_py.trace import CMD_IN, GC_START, GC_STOP, TICK, Trace


def test_a_trace_is_off_without_a_directory(tmp_path, monkeypatch):
    monkeypatch.delenv("PAR4_TRACE_DIR", raising=False)
    t = Trace("plant")
    assert not t
    t.event(TICK)
    t.save()
    assert t.n == 0 and not list(tmp_path.iterdir())


def test_events_and_message_info_are_saved(tmp_path):
    t = Trace("plant", str(tmp_path))
    t.event(TICK)
    t.event(CMD_IN, {"source_timestamp": 5, "received_timestamp": 7, "publication_sequence_number": 3})
    t.save()
    data = np.load(tmp_path / "plant.trace.npz")
    rows = data["rows"]
    assert rows[:, 0].tolist() == [TICK, CMD_IN]
    assert rows[1, 2:].tolist() == [5, 7, 3] and rows[1, 1] >= rows[0, 1] > 0
    assert int(data["clock_offset_ns"]) > 0


def test_collections_are_traced(tmp_path):
    import gc

    t = Trace("plant", str(tmp_path))
    gc.collect(0)
    t.save()
    rows = np.load(tmp_path / "plant.trace.npz")["rows"]
    assert {GC_START, GC_STOP} <= set(rows[:, 0].tolist())
    assert t._on_gc not in gc.callbacks  # saving unhooks it


def test_a_watched_callback_that_stalls_leaves_every_threads_stack(tmp_path, monkeypatch):
    """Trace.watch: off, the callback itself; on, a call still running after PAR4_TRACE_STALL_MS
    has the stacks written while it is stuck (naming where), and a quick one writes nothing."""
    import time

    def stuck_in_here(x: int) -> int:
        time.sleep(0.3)
        return x + 1

    def quick(x: int) -> int:
        return x

    assert Trace("off", None).watch(quick) is quick
    monkeypatch.setenv("PAR4_TRACE_STALL_MS", "30")
    trace = Trace("probe", str(tmp_path))
    assert trace.watch(quick)(3) == 3
    assert trace.watch(stuck_in_here)(1) == 2
    assert trace.watch(quick)(4) == 4
    time.sleep(0.1)  # a cancelled watch never fires late
    trace.save()
    text = (tmp_path / "probe.stalls.txt").read_text()
    assert text.count("Timeout (0:00:00.030000)!") == 1 and "stuck_in_here" in text
    took = re.search(r"\^ stuck_in_here from ([\d.]+) \(system clock\) ran ([\d.]+) ms", text)
    assert took and float(took.group(2)) >= 300 and abs(float(took.group(1)) - time.time()) < 60
    assert trace.watch(quick).__wrapped__ is quick  # rclpy reads the callback's own signature
