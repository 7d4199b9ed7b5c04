"""The CAN path in one process (python-can's `virtual` bus): the DBC and its codec, the bridge's
can backend against the emulated cell (bit-identical to the simulated backend in lockstep), and
the bus faults: lost, late, repeated frames, wrong DLC, unknown IDs, a silent board, bus-off and a
failing send each end in the backend's `fault` (the plant node's torque off) or are dropped and
counted; never in a reading or a torque nobody sent."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from par4_control.config import ConfigError, load_node_params
from par4_sim.drives import DriveParams, code_torque, condition_command, dac_codes
from par4_sim.faults import FaultState
from par4_sim.plant import Plant

pytest.importorskip("cantools")
from par4_can.backend import CanBackend  # noqa: E402
from par4_can.codec import BOARDS, DEFAULT_DBC, CellCodec, FrameError, open_bus  # noqa: E402
from par4_can.emulator import CellEmulator, Injection  # noqa: E402

PARAMS = load_node_params("plant")
_channels = itertools.count()


def cell_params(**extra) -> dict:
    return dict(PARAMS, **{"can.interface": "virtual", "can.channel": f"test_can_{next(_channels)}",
                           "can.emulated": True, "can.response_timeout": 1.0}, **extra)


class Cell:
    """An emulator thread and a Plant on the can backend, on one virtual bus."""

    def __init__(self, params: dict, injections: list[str] = (), lockstep: bool = True) -> None:
        self.emu_bus = open_bus("virtual", params["can.channel"], 0)
        self.emu = CellEmulator(params, self.emu_bus, CellCodec(""), lockstep=lockstep,
                                injections=[Injection.parse(t) for t in injections])
        self.thread = threading.Thread(target=self.emu.run, daemon=True)
        self.thread.start()
        self.plant = Plant(params, backend=CanBackend(params, lockstep=lockstep))
        self.plant.reset()
        self.backend: CanBackend = self.plant.backend  # type: ignore[assignment]

    def close(self) -> None:
        self.emu.running = False
        self.thread.join(2.0)
        self.backend.close()
        self.emu_bus.shutdown()


@pytest.fixture
def cell() -> Iterator[Cell]:
    c = Cell(cell_params())
    yield c
    c.close()


def commands(plant: Plant, n: int, seed: int = 3) -> Iterator[tuple[int, np.ndarray | None, bool]]:
    """A command sequence that visits everything the drive chain does: saturation, periods
    without a fresh command, torque off."""
    rng = np.random.default_rng(seed)
    hold = Plant(PARAMS).holding_torque()
    for k in range(n):
        tau = hold + rng.normal(0.0, 20.0, 4) if k % 7 else hold * 12.0
        yield k, (None if 60 <= k < 64 else tau), k % 5 != 3


# ---- DBC and codec ----------------------------------------------------------------------------------

def test_dbc_scales_are_the_plant_drive_parameters():
    codec = CellCodec("")
    d = DriveParams.from_params(PARAMS)
    h = float(PARAMS["sample_time"]) / int(PARAMS["internal_steps"])
    codec.check_against(d.dac_step, d.encoder_step, d.encoder_step / h, d.command_bits)
    assert codec.cmd[1].get_signal_by_name("DAC_A").scale * 2 ** (d.command_bits - 1) * d.torque_per_volt == \
        pytest.approx(95.0)  # +-8 V is the drives' rated +-95 N·m at the joint
    with pytest.raises(ConfigError, match="factor"):
        codec.check_against(d.dac_step * 2, d.encoder_step, d.encoder_step / h, d.command_bits)
    with pytest.raises(ConfigError, match="wide"):
        codec.check_against(d.dac_step, d.encoder_step, d.encoder_step / h, 13)  # EFF is 12 bits


def test_a_dbc_that_differs_is_data_not_code(tmp_path: Path):
    """Another firmware's IDs: edit the DBC, the codec follows; a DBC without a needed message is refused."""
    moved = tmp_path / "moved.dbc"
    moved.write_text(DEFAULT_DBC.read_text().replace("BO_ 385 STATE_B1", "BO_ 1281 STATE_B1"))
    assert CellCodec(moved).state[1].frame_id == 1281
    broken = tmp_path / "broken.dbc"
    broken.write_text(DEFAULT_DBC.read_text().replace("MOTION_B2", "SOMETHING_ELSE"))
    with pytest.raises(ConfigError, match="MOTION_B2"):
        CellCodec(broken)


def test_frames_round_trip_and_bad_frames_are_named():
    codec = CellCodec("")
    m = codec.encode_cmd(2, (-2048, 2047), (True, False), False, 300, 7)
    f = codec.decode(m)
    assert (f.kind, f.board) == ("CMD", 2)
    assert f.values == {"DAC_A": -2048, "DAC_B": 2047, "CLIP_A": 1, "CLIP_B": 0, "TORQUE_OFF": 0, "PERIOD": 300 % 256,
                        "COUNTER": 7}
    s = codec.decode(codec.encode_state(1, (-409600, 8388607), {"ENABLED": True}, 5)).values
    assert (s["POS_A"], s["POS_B"], s["ENABLED"], s["SAT_A"], s["PERIOD"]) == (-409600, 8388607, 1, 0, 5)
    with pytest.raises(ValueError, match="range"):
        codec.encode_state(1, (8388608, 0), {}, 5)
    assert codec.decode(codec.encode_fault(5, 2.0)).values == {"PAYLOAD_MASS": 2.0}
    short = can.Message(arbitration_id=m.arbitration_id, is_extended_id=False, data=bytes(m.data)[:-1])
    with pytest.raises(FrameError) as exc:
        codec.decode(short)
    assert exc.value.kind == "bad_dlc"
    with pytest.raises(FrameError) as exc:
        codec.decode(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    assert exc.value.kind == "unknown_id"


def test_the_bus_carries_exactly_the_simulated_dac_code():
    """Any torque: the codes on the bus give back the simulator's conditioned command, bit for bit."""
    d = DriveParams.from_params(PARAMS)
    codec = CellCodec("")
    rng = np.random.default_rng(0)
    for tau in [*rng.normal(0, 60, (300, 4)), np.array([95.0, -95.0, 94.99, -1e9]), np.zeros(4)]:
        codes, clipped = dac_codes(tau, d)
        got = [codec.decode(codec.encode_cmd(b, tuple(codes[2 * b - 2:2 * b]), (False, False), False, 0, 0))
               for b in BOARDS]
        on_bus = [got[0].values["DAC_A"], got[0].values["DAC_B"], got[1].values["DAC_A"], got[1].values["DAC_B"]]
        assert np.array_equal(code_torque(on_bus, d), condition_command(tau, d))


def test_bus_load_figures_from_the_dbc():
    codec = CellCodec("")
    assert CellCodec.frame_bits(8) == 135 and CellCodec.frame_bits(0) == 55  # worst case, stuffed
    frames = codec.period_frames(lockstep=True)
    assert [m.name for m in frames] == ["SYNC", "CMD_B1", "CMD_B2", "STATE_B1", "STATE_B2", "MOTION_B1", "MOTION_B2"]
    assert len(codec.period_frames(lockstep=True, emulated=True)) == 11


# ---- the can backend against the emulated cell ----------------------------------------------------

def test_lockstep_over_can_is_bit_identical_to_the_simulated_backend(cell: Cell):
    sim = Plant(PARAMS)
    sim.reset()
    faults = FaultState(alpha=(0.8, 1.0, 1.0, 0.9), payload_mass=2.0, sensor_noise_std=1e-4, encoder_dropout=0.02,
                        command_delay_steps=1)
    for p in (sim, cell.plant):
        p.set_faults(faults)
    for k, tau, fresh in commands(sim, 240):
        if k in (100, 120):
            for p in (sim, cell.plant):
                p.set_brake(k == 100)
        a, b = sim.step(tau, fresh=fresh), cell.plant.step(tau, fresh=fresh)
        for name in ("t", "q", "qd", "effort", "saturated", "pose"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
    assert cell.backend.fault == ""
    assert cell.emu.counts["fault_states"] == 1 and cell.emu.counts["torque_off"] > 0
    assert cell.backend.counts["lost_periods"] == 0


def run_cell(injections: list[str], n: int = 40, **extra) -> tuple[Cell, list, list[str]]:
    c = Cell(cell_params(**extra), injections)
    try:
        states, faults = [], []
        for _, tau, fresh in commands(c.plant, n):
            states.append(c.plant.step(tau, fresh=fresh))
            faults.append(c.backend.fault)
    finally:
        c.close()
    return c, states, faults


@pytest.fixture(scope="module")
def reference() -> list:
    return run_cell([])[1]


@pytest.mark.parametrize("inject", ["repeat:1:10", "unknown:2:10"])
def test_repeated_frames_and_unknown_ids_are_dropped_and_change_nothing(inject, reference):
    c, states, faults = run_cell([inject])
    assert not any(faults)
    for a, b in zip(reference, states, strict=True):
        assert np.array_equal(a.q, b.q) and np.array_equal(a.effort, b.effort)
    kind = {"repeat": "repeated", "unknown": "unknown_id"}[inject.split(":")[0]]
    assert c.backend.counts[kind] >= 1


@pytest.mark.parametrize("inject", ["drop:1:10:3", "late:2:10", "dlc:1:10"])
def test_lost_late_and_bad_frames_up_to_the_limit_hold_the_reading(inject, reference):
    """Up to can.max_lost_periods (3) lost periods in a row: the board's joints hold their last
    reading (never a value it did not send), no fault; its next sample is taken again. Step i
    takes sample i + 1, so samples 10.. are lost at steps 9.."""
    c, states, faults = run_cell([inject])
    kind, board = inject.split(":")[:2]
    n = int(inject.split(":")[3]) if inject.count(":") == 3 else 1
    assert not any(faults)
    j = slice(2 * int(board) - 2, 2 * int(board))
    for k in range(9, 9 + n):
        assert np.array_equal(states[k].q[j], reference[8].q[j])  # sample 9's
        assert not np.array_equal(reference[k].q[j], reference[8].q[j])  # (the arm moves meanwhile)
    assert c.backend.counts["lost_periods"] == n
    counted = {"late": "late", "dlc": "bad_dlc"}.get(kind)
    if counted:
        assert c.backend.counts[counted] >= 1
    for a, b in zip(reference[9 + n:], states[9 + n:], strict=True):  # open-loop commands: the same motion
        assert np.array_equal(a.q, b.q)


def test_more_lost_periods_than_tolerated_is_a_fault_that_clears_when_the_board_answers():
    _, _, faults = run_cell(["drop:2:10:4"])
    assert not any(faults[:12])
    assert "board(s) [2] silent for 4 periods (limit 3)" in faults[12]
    assert "" in faults[13:16] and faults[-1] == ""  # its next sample (within SILENT_WAIT, 50 ms)


def test_a_silent_board_is_a_fault_after_the_tolerated_periods_and_the_cell_gets_torque_off():
    c, _, faults = run_cell(["silent:1:10"], n=20)
    first = next(i for i, f in enumerate(faults) if f)
    assert first == 9 + 3 and "board(s) [1] silent" in faults[first]
    assert all(faults[first:])


def test_bus_off_turns_the_cell_off_and_it_comes_back_disabled():
    c = Cell(cell_params(), ["busoff:2:10:5"])
    try:
        faults = []
        for _, tau, fresh in commands(c.plant, 24):
            c.plant.step(tau, fresh=fresh)
            faults.append(c.backend.fault)
            if c.backend.fault and not c.plant.brake_engaged:  # what the plant node does
                c.plant.backend.torque_off()
                c.plant.set_brake(True)
        assert "board(s) [1, 2] silent" in faults[12]  # the emulated cell's two boards share the bus-off
        assert c.emu.counts["bus_off"] == 1 and c.emu.recovered
        assert faults[-1] == ""  # back, and disabled as asked: no servo-off complaint while braked
        c.plant.set_brake(False)  # the enable sequence
        c.plant.step(None)
        c.plant.step(None)
        assert c.backend.fault == "" and not c.emu.recovered
    finally:
        c.close()


class FailingBus(can.BusABC):
    """A bus whose sends fail as SocketCAN's do when the controller is bus-off."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner, self.fail = inner, False
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        if self.fail:
            raise can.CanOperationError("Failed to transmit: No buffer space available [Error Code 105]")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_a_failing_send_is_a_fault_at_once():
    params = cell_params()
    emu_bus = open_bus("virtual", params["can.channel"], 0)
    emu = CellEmulator(params, emu_bus, CellCodec(""), lockstep=True)
    thread = threading.Thread(target=emu.run, daemon=True)
    thread.start()
    bus = FailingBus(open_bus("virtual", params["can.channel"], 0))
    backend = CanBackend(params, bus=bus, lockstep=True)
    try:
        plant = Plant(params, backend=backend)
        plant.reset()
        plant.step(np.zeros(4))
        assert backend.fault == ""
        bus.fail = True
        plant.step(np.zeros(4))
        assert "CAN send failed (bus-off?)" in backend.fault and backend.counts["tx_errors"] >= 1
        bus.fail = False
        plant.step(np.zeros(4))
        assert "send failed" not in backend.fault
    finally:
        emu.running = False
        thread.join(2.0)
        backend.close()
        emu_bus.shutdown()


def test_the_boards_refuse_repeated_and_late_commands(cell: Cell):
    codec, b = cell.backend.codec, cell.backend
    cell.plant.step(np.full(4, 10.0))
    before = cell.emu.codes()
    last_b1 = b.cmd_counter - 1  # the counter of board 1's CMD of that step (board 2's came after)
    cell.backend.bus.send(codec.encode_cmd(1, (100, 100), (False, False), False, b.tick, last_b1))  # repeated
    cell.backend.bus.send(codec.encode_cmd(1, (200, 200), (False, False), False, b.tick - 1, last_b1 + 5))  # late
    cell.backend.advance()
    assert cell.emu.counts["repeated_cmd"] == 1 and cell.emu.counts["late_cmd"] == 1
    assert cell.emu.codes() == before
    assert cell.backend.counts["board_1_rx_errors"] == 1


def test_a_cell_that_does_not_answer_at_start_is_a_fault_not_a_crash(monkeypatch):
    import par4_can.backend as backend_mod

    monkeypatch.setattr(backend_mod, "START_TIMEOUT", 0.5)
    params = cell_params()
    backend = CanBackend(params, lockstep=True)
    try:
        plant = Plant(params, backend=backend)
        plant.reset()
        assert "no answer from board(s) [1, 2]" in backend.fault
        plant.step(None)  # lockstep goes on (the node disables and keeps serving)
    finally:
        backend.close()
