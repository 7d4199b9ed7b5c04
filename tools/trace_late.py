#!/usr/bin/env python3
"""Where the time went in the periods whose command came late, from the loop nodes' traces.

    PAR4_TRACE_DIR=/tmp/tr .venv/bin/par4 launch --mode realtime --duration 50
    .venv/bin/python tools/trace_late.py /tmp/tr

Each of the plant's states is followed to the command that answered it, by the writers' sequence
numbers (the k-th state the plant published is the controller's STATE_IN with sequence k; the
command published after it is the plant's CMD_IN with that command's sequence). A period is late
when the plant took that command after it had published its next state (a tick takes what was
delivered before it, so that is the plant's own count of a period without a fresh command). Its
time is split into the stages of the round trip (ms; the DDS receive times are on the system
clock, mapped with the offset read at start):
  state dds    plant published the state -> the controller's middleware received it
  ctrl wake    received -> the controller's callback ran
  ctrl tick    the callback ran -> the command was published
  cmd dds      published -> the plant's middleware received it
Printed: the median of each stage over all periods, and each late period's stages, with the
largest stage named. See par4_msgs_py/trace.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from par4_msgs_py.trace import CMD_IN, CMD_OUT, STATE_IN, STATE_OUT

STAGES = ("state dds", "ctrl wake", "ctrl tick", "cmd dds")


def round_trips(plant: np.lib.npyio.NpzFile, ctrl: np.lib.npyio.NpzFile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stages (n, 4) in ms, late (n,) bool, the state's sequence number (n,)) for every state the
    controller answered."""
    p, c = plant["rows"], ctrl["rows"]
    p_off, c_off = int(plant["clock_offset_ns"]), int(ctrl["clock_offset_ns"])
    state_out = p[p[:, 0] == STATE_OUT, 1]  # k-th published state at state_out[k - 1]
    cmd_in = {int(r[4]): r for r in p[p[:, 0] == CMD_IN]}  # by the command's sequence number
    stages, late, seqs = [], [], []
    cmd_seq = 0
    pending: np.ndarray | None = None  # the STATE_IN the next CMD_OUT answers
    for r in c:
        if r[0] == STATE_IN:
            pending = r
        elif r[0] == CMD_OUT:
            cmd_seq += 1
            if pending is None or not 1 <= pending[4] <= len(state_out) or cmd_seq not in cmd_in:
                pending = None
                continue
            sent = state_out[pending[4] - 1]
            arrived = cmd_in[cmd_seq][3] - p_off  # the plant middleware's receive time, monotonic
            stages.append(((pending[3] - c_off - sent) / 1e6, (pending[1] - (pending[3] - c_off)) / 1e6,
                           (r[1] - pending[1]) / 1e6, (arrived - (r[1])) / 1e6))
            nxt = state_out[pending[4]] if pending[4] < len(state_out) else np.inf
            late.append(cmd_in[cmd_seq][1] > nxt)
            seqs.append(int(pending[4]))
            pending = None
    return np.array(stages).reshape(-1, 4), np.array(late, dtype=bool), np.array(seqs, dtype=int)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    args = ap.parse_args()
    stages, late, seqs = round_trips(np.load(args.dir / "plant.trace.npz"), np.load(args.dir / "controller.trace.npz"))
    print(f"{len(stages)} round trips, {int(late.sum())} late; median ms: "
          + ", ".join(f"{n} {v:.3f}" for n, v in zip(STAGES, np.median(stages, axis=0), strict=True)))
    for k in np.flatnonzero(late):
        s = stages[k]
        print(f"  state {seqs[k]}: " + ", ".join(f"{n} {v:.3f}" for n, v in zip(STAGES, s, strict=True))
              + f"  -> {STAGES[int(np.argmax(s))]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
