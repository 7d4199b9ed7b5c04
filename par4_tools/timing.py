"""How the real-time 200 Hz loop behaved, from a bag alone (its send times; see recorder_node).

Every figure comes from the publishers' own send times (MCAP publish time = rmw source timestamp),
never from when the recorder happened to receive or take a sample:

- control period: between consecutive plant states (/par4/joint_states), consecutive by the
  plant's publication sequence number (a state the bag lacks never doubles a period);
- state -> command latency: a command's send time minus the send time of the state it answers.
  The command is paired with the /par4/controller_state of the same tick (the controller publishes
  both once per tick, so their sequence numbers are equal; by send order when a bag has none), whose
  row "stamp" holds [tick time = the answered state's header stamp, tick index, code, 0];
- periods without a fresh command: plant periods (state k sent .. state k+1 sent) in which no
  command was sent, the plant's own criterion (its watchdog counts any valid command), counted from
  the first command on and not where the bag lacks commands (a gap in their sequence numbers);
- watchdog trips: the plant's running count `watchdog_trips` on /diagnostics ("par4/plant"), when
  it reports one.

Lockstep bags carry sim time, in which these figures do not exist: `analyse` says so.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from par4_msgs_py.wiring import CONTROLLER_STATE_LAYOUT, CONTROLLER_STATE_ROWS, TOPICS, diagnostic_name

from . import bag

JS, CMD, CS, DIAG = (TOPICS[k].name for k in ("joint_states", "torque_command", "controller_state", "diagnostics"))
TOPICS_NEEDED = (JS, CMD, CS, DIAG)
PLANT_STATUS = diagnostic_name("plant")  # the default cell's
STAMP_ROW = CONTROLLER_STATE_ROWS.index("stamp")
MATCH_NS = 1_000  # a tick time (float64 s of the epoch, ~0.2 us resolution) matches a header stamp


@dataclass
class Timing:
    applies: bool
    reason: str = ""  # why not, when it does not apply
    periods: int = 0  # plant periods measured
    period_ms: tuple[float, float, float] = (np.nan, np.nan, np.nan)  # p50, p99, max
    paired: int = 0  # commands paired with the state they answer
    latency_ms: tuple[float, float] = (np.nan, np.nan)  # p50, p99
    unanswered: int = 0  # commands answering no recorded state (the controller's own timer)
    judged: int = 0  # periods judged for a fresh command
    no_fresh: int = 0
    watchdog_trips: int | None = None
    plant_late_commands: int | None = None  # the plant's own count, when it reports one
    receive_delay_ms: tuple[float, float] = (np.nan, np.nan)  # states: log - publish time, p50 / p99
    missing: dict[str, int] = field(default_factory=dict)  # samples the bag lacks (sequence gaps)
    # For the figure: per paired command, time since the first state (s) and latency (ms).
    latency_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    latency: np.ndarray = field(default_factory=lambda: np.zeros(0))
    period_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    period: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sample_time: float = float("nan")  # s, the control period of the run (see recorded_period)
    sample_time_source: str = ""

    @property
    def no_fresh_per_10k(self) -> float:
        return 1e4 * self.no_fresh / self.judged if self.judged else float("nan")


def kind(custom: Mapping[str, str]) -> str:
    """'realtime' (send times kept), 'lockstep' (sim time) or 'unknown' (an older bag)."""
    if custom.get("par4.clock") == "sim_time" or custom.get("mode") == "lockstep" or "/clock" in custom.get(
            "par4.log_time", ""):
        return "lockstep"
    if custom.get("par4.publish_time") == "source_timestamp":
        return "realtime"
    return "unknown"


def recorded_period(custom: Mapping[str, str], stamps_ns: np.ndarray) -> tuple[float, str]:
    """(control period in s, where it came from): the bag's own `sample_time` (written at record
    time), else the median spacing of the plant's state stamps (the plant stamps every period), so
    an old bag is judged by its own period, never by what config/ says today."""
    try:
        return float(json.loads(custom["sample_time"])), "the bag's metadata"
    except (KeyError, ValueError, TypeError):
        pass
    d = np.diff(np.unique(stamps_ns))
    if d.size:
        return float(np.median(d)) * 1e-9, "the median spacing of the plant's state stamps (not in the bag's metadata)"
    return float("nan"), "unknown (not in the bag's metadata, too few states)"


def header_stamp_ns(data: bytes) -> int:
    """The header stamp of a CDR message that starts with std_msgs/Header (e.g. JointState)."""
    little = data[1] == 1
    sec, nsec = struct.unpack("<iI" if little else ">iI", data[4:12])
    return sec * 1_000_000_000 + nsec


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def _gaps(seq: np.ndarray) -> int:
    """Samples missing between the first and the last sequence number seen."""
    s = np.unique(seq[seq > 0])
    return int(s[-1] - s[0] + 1 - s.size) if s.size else 0


def analyse(msgs: Iterable[bag.RawMessage], custom: Mapping[str, str]) -> Timing:
    mode = kind(custom)
    if mode == "lockstep":
        return Timing(False, "lockstep run: the bag's times are sim time, in which the loop has no timing")
    if mode != "realtime":
        return Timing(False, "the bag keeps no send times (recorded before the recorder kept them)")
    by: dict[str, list[bag.RawMessage]] = {t: [] for t in TOPICS_NEEDED}
    for m in msgs:
        if m.topic in by:
            by[m.topic].append(m)
    out = Timing(True)
    out.missing = {t: _gaps(np.array([m.sequence for m in by[t]], np.int64)) for t in (JS, CMD, CS)}

    # Plant states, in send order.
    states = sorted(by[JS], key=lambda m: (m.publish_time_ns, m.sequence))
    if len(states) < 2:
        return Timing(False, "fewer than two plant states in the bag")
    js_pub = np.array([m.publish_time_ns for m in states], np.int64)
    js_seq = np.array([m.sequence for m in states], np.int64)
    js_stamp = np.array([header_stamp_ns(m.data) for m in states], np.int64)
    t0 = js_pub[0]
    out.sample_time, out.sample_time_source = recorded_period(custom, js_stamp)
    out.receive_delay_ms = tuple(_pct((np.array([m.log_time_ns for m in states]) - js_pub) * 1e-6, q)
                                 for q in (50, 99))
    consecutive = (np.diff(js_seq) == 1) if np.all(js_seq > 0) else np.ones(js_seq.size - 1, bool)
    period = np.diff(js_pub)[consecutive] * 1e-6
    out.periods = int(period.size)
    out.period_ms = (_pct(period, 50), _pct(period, 99), float(period.max()) if period.size else np.nan)
    out.period_t = (js_pub[1:][consecutive] - t0) * 1e-9
    out.period = period

    # Commands paired with their controller state, then with the state that state answered.
    cmds = sorted(by[CMD], key=lambda m: (m.publish_time_ns, m.sequence))
    cmd_pub = np.array([m.publish_time_ns for m in cmds], np.int64)
    cmd_seq = np.array([m.sequence for m in cmds], np.int64)
    pairs = _pair(cmds, by[CS], out.sample_time)
    order = np.argsort(js_stamp, kind="stable")
    stamps_sorted = js_stamp[order]
    lat_t, lat = [], []
    for cmd_pub_ns, tick_s in pairs:
        tick_ns = int(round(tick_s * 1e9))
        i = int(np.searchsorted(stamps_sorted, tick_ns))
        near = [j for j in (i - 1, i) if 0 <= j < stamps_sorted.size and abs(stamps_sorted[j] - tick_ns) <= MATCH_NS]
        if not near:
            out.unanswered += 1
            continue
        k = order[near[0]]
        lat_t.append((cmd_pub_ns - t0) * 1e-9)
        lat.append((cmd_pub_ns - js_pub[k]) * 1e-6)
    out.latency_t, out.latency = np.array(lat_t), np.array(lat)
    out.paired = int(out.latency.size)
    out.latency_ms = (_pct(out.latency, 50), _pct(out.latency, 99))

    # Periods without a fresh command, from the first command on, where the bag has the commands.
    if cmd_pub.size:
        starts, ends = js_pub[:-1][consecutive], js_pub[1:][consecutive]
        counted = starts >= cmd_pub[0]  # before its first command the plant expects none either
        if np.all(cmd_seq > 0):
            # A hole in the commands' sequence numbers: periods between its two neighbours are unknown.
            holes = np.flatnonzero(np.diff(cmd_seq) > 1)
            for h in holes:
                counted &= ~((ends > cmd_pub[h]) & (starts < cmd_pub[h + 1]))
        first = np.searchsorted(cmd_pub, starts, side="left")  # first command sent at or after the start
        fresh = (first < cmd_pub.size) & (cmd_pub[np.minimum(first, cmd_pub.size - 1)] < ends)
        out.judged = int(counted.sum())
        out.no_fresh = int((counted & ~fresh).sum())

    out.watchdog_trips, out.plant_late_commands = _plant_counts(
        by[DIAG], diagnostic_name("plant", bag.cell_of(custom)))
    return out


def _pair(cmds: list[bag.RawMessage], states: list[bag.RawMessage], period_s: float) -> list[tuple[int, float]]:
    """(command send time, tick time of its controller state) per command that has one."""
    ticks: list[tuple[int, int, float]] = []  # (sequence, send time, tick time)
    for m in states:
        try:
            data = np.asarray(bag.deserialize(m.data, m.msgtype).data, float)
        except Exception:  # an undecodable sample pairs with nothing
            continue
        if data.size == CONTROLLER_STATE_LAYOUT.size:
            tick = float(data.reshape(CONTROLLER_STATE_LAYOUT.shape)[STAMP_ROW, 0])
            ticks.append((m.sequence, m.publish_time_ns, tick))
    if not ticks or not cmds:
        return []
    if all(s > 0 for s, _, _ in ticks) and all(c.sequence > 0 for c in cmds):
        # Equal sequence numbers = the same tick, however long the controller was preempted
        # between its two publishes.
        by_seq = {s: tick for s, _, tick in ticks}
        return [(c.publish_time_ns, by_seq[c.sequence]) for c in cmds if c.sequence in by_seq]
    # No sequence numbers: each controller state with the latest command sent before it, within
    # a period (the state goes out right after its command).
    ticks.sort(key=lambda t: t[1])
    cmd_pub = np.array([c.publish_time_ns for c in cmds], np.int64)
    cmd_pub.sort()
    out = []
    period_ns = period_s * 1e9
    for _, pub, tick in ticks:
        i = int(np.searchsorted(cmd_pub, pub, side="right")) - 1
        if i >= 0 and pub - cmd_pub[i] < period_ns:
            out.append((int(cmd_pub[i]), tick))
    return out


def _plant_counts(diags: list[bag.RawMessage], status: str = PLANT_STATUS) -> tuple[int | None, int | None]:
    """The plant's last reported `watchdog_trips` and `late_commands` (None when never reported)."""
    trips = late = None
    for m in sorted(diags, key=lambda m: m.publish_time_ns):
        try:
            msg = bag.deserialize(m.data, m.msgtype)
        except Exception:
            continue
        for st in msg.status:
            if st.name != status:
                continue
            values = {kv.key: kv.value for kv in st.values}
            trips = _int(values.get("watchdog_trips"), trips)
            late = _int(values.get("late_commands"), late)
    return trips, late


def _int(text: str | None, default: int | None) -> int | None:
    try:
        return int(text) if text is not None else default
    except ValueError:
        return default
