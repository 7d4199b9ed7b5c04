"""Event traces of the real-time loop, for finding where a period went (off unless asked for).

`PAR4_TRACE_DIR=DIR` makes each instrumented node keep, in preallocated arrays, one row per event:
(event code, CLOCK_MONOTONIC ns at the event, DDS source timestamp ns, DDS received timestamp ns,
sequence number). At exit the node writes `DIR/<node>.trace.npz`. A row costs about 2 µs and
never allocates (1.7–2.6 µs measured on this machine under load, 0.3 µs when tracing is off), small
against a 5 ms period. The DDS timestamps are on the system clock; `clock_offset_ns` in the file
(system - monotonic, read at start) maps them.

A callback wrapped by `watch` that runs longer than `PAR4_TRACE_STALL_MS` (default 50 ms) has
every thread's Python stack written to `DIR/<node>.stalls.txt` at that moment, while it is still
stuck (faulthandler's watchdog thread): where a stalled tick waits, not only that it did.
"""

from __future__ import annotations

import faulthandler
import functools
import gc
import os
import time
from pathlib import Path

import numpy as np

# event codes
TICK = 1  # a timer period began (plant: real-time tick; controller: its zero-torque timer)
STATE_IN = 2  # a joint state callback ran (controller)
CMD_OUT = 3  # a command was published (controller)
CMD_IN = 4  # a command callback ran (plant)
STATE_OUT = 5  # a joint state was published (plant)
DISABLE = 6  # the drives were turned off (plant)
GC_START = 7  # a garbage collection began (generation in the sequence column)
GC_STOP = 8  # ... and ended
NAMES = {TICK: "TICK", STATE_IN: "STATE_IN", CMD_OUT: "CMD_OUT", CMD_IN: "CMD_IN", STATE_OUT: "STATE_OUT",
         DISABLE: "DISABLE", GC_START: "GC_START", GC_STOP: "GC_STOP"}
CAPACITY = 1 << 20


class Trace:
    def __init__(self, name: str, directory: str | None = None) -> None:
        directory = directory if directory is not None else os.environ.get("PAR4_TRACE_DIR")
        self.path = Path(directory) / f"{name}.trace.npz" if directory else None
        self.rows = np.zeros((CAPACITY if self.path else 0, 5), dtype=np.int64)
        self.n = 0
        self.offset = time.time_ns() - time.monotonic_ns()
        self._stalls = None
        if self.path is not None:
            gc.callbacks.append(self._on_gc)  # collections pause every thread of the process
            self.stall_s = float(os.environ.get("PAR4_TRACE_STALL_MS", "50")) / 1000.0

    def _on_gc(self, phase: str, info: dict) -> None:
        self.event(GC_START if phase == "start" else GC_STOP,
                   {"publication_sequence_number": info.get("generation", -1)})

    def __bool__(self) -> bool:
        return self.path is not None

    def event(self, code: int, info: dict | None = None) -> None:
        if self.path is None or self.n >= CAPACITY:
            return
        row = self.rows[self.n]
        row[0], row[1] = code, time.monotonic_ns()
        if info:
            row[2] = info.get("source_timestamp", 0)
            row[3] = info.get("received_timestamp", 0)
            row[4] = info.get("publication_sequence_number", 0)
        self.n += 1

    def watch(self, fn):
        """`fn` as is when tracing is off; else wrapped so that a call still running after
        stall_s dumps every thread's stack (see the module's docstring)."""
        if self.path is None:
            return fn

        @functools.wraps(fn)
        def watched(*args, **kwargs):
            if self._stalls is None:  # faulthandler writes to the descriptor itself: no buffer
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._stalls = open(self.path.with_name(self.path.name.replace(".trace.npz", ".stalls.txt")), "wb", 0)
            faulthandler.dump_traceback_later(self.stall_s, repeat=False, file=self._stalls)
            began, wall = time.monotonic(), time.time()
            try:
                return fn(*args, **kwargs)
            finally:
                faulthandler.cancel_dump_traceback_later()
                took = time.monotonic() - began
                if took > self.stall_s:  # the stack above is this call's: say when and how long
                    self._stalls.write(f"^ {fn.__name__} from {wall:.6f} (system clock) ran {took * 1e3:.1f} ms\n\n"
                                       .encode())
        return watched

    def save(self) -> None:
        if self.path is None:
            return
        if self._stalls is not None:
            faulthandler.cancel_dump_traceback_later()
            self._stalls.close()
            self._stalls = None
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(self.path, rows=self.rows[: self.n], clock_offset_ns=self.offset)
