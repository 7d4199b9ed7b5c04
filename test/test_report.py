"""The report from synthetic bags (written with par4_tools.bag, serialised by the rosbags typestore)
with known errors: RMSE equals the analytic value, the CSV is exact, figures exist, paper cited."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from par4_control import metrics as M
from par4_msgs_py import wiring
from par4_tools import bag, report

RATE = 200.0
DURATION = 10.0  # s: 5 whole periods of the error sinusoid, so mean(sin^2) = 1/2 exactly
F_ERR = 0.5  # Hz
AMP = {"pd": 0.01, "spd": 0.006, "spd_tde": 0.001}  # rad, tracking error amplitude
PHASE = np.array([0.0, 0.5, 1.0, 1.5])  # rad, per joint
SCALE = np.array([1.0, 0.8, 1.2, 0.9])  # per joint amplitude factor
IDLE = 3  # leading ticks without control output (all-zero rows)
LIMIT = 1.0  # N·m, torque limit passed in custom_data
TAU = np.array([2.0, 0.5, -2.0, 0.0])  # first half of the run; zero after


def store():
    return bag.typestore()


def _t(sec_float: float):
    ns = int(round(sec_float * 1e9))
    return store().types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(t: float, frame: str = ""):
    return store().types["std_msgs/msg/Header"](stamp=_t(t), frame_id=frame)


def f64array(layout: wiring.Layout, values: np.ndarray):
    T = store().types
    dims, stride = [], layout.size
    for label, size in layout.dims:
        dims.append(T["std_msgs/msg/MultiArrayDimension"](label=label, size=size, stride=stride))
        stride //= size
    return T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0),
        data=np.asarray(values, float).reshape(-1))


def pose(t: float, x: float, y: float):
    T = store().types
    return T["geometry_msgs/msg/PoseStamped"](header=_header(t, "base"), pose=T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=-0.5),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))


def task_reference(times: np.ndarray):
    T = store().types
    w = 0.2 * np.pi
    points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.array([0.1 * np.cos(w * t), 0.1 * np.sin(w * t), -0.5, 0.0]),
        velocities=np.zeros(4), accelerations=np.zeros(4), effort=np.zeros(0),
        time_from_start=store().types["builtin_interfaces/msg/Duration"](sec=int(t), nanosec=0))
        for t in times]
    return T["trajectory_msgs/msg/JointTrajectory"](header=_header(0.0), joint_names=list(wiring.POSE_NAMES),
                                                    points=points)


def param_event(t: float, name: str, values: list[float]):
    T = store().types
    value = T["rcl_interfaces/msg/ParameterValue"](
        type=8, bool_value=False, integer_value=0, double_value=0.0, string_value="",
        byte_array_value=np.zeros(0, np.uint8), bool_array_value=np.zeros(0, bool),
        integer_array_value=np.zeros(0, np.int64),
        double_array_value=np.array(values), string_array_value=[])
    return T["rcl_interfaces/msg/ParameterEvent"](
        stamp=_t(t), node="/controller", new_parameters=[], deleted_parameters=[],
        changed_parameters=[T["rcl_interfaces/msg/Parameter"](name=name, value=value)])


def errors(controller: str, t: np.ndarray) -> np.ndarray:
    return AMP[controller] * SCALE * np.sin(2 * np.pi * F_ERR * t[:, None] + PHASE)


def write_run(path: Path, case: str | None, controller: str, custom: bool = True) -> None:
    n = int(DURATION * RATE)
    t = np.arange(n) / RATE
    q_d = 0.3 * np.sin(0.2 * np.pi * t[:, None] + PHASE)
    e = errors(controller, t)
    q = q_d - e
    tau = np.where((np.arange(n) < n // 2)[:, None], TAU, 0.0)
    meta = {"case": case, "controller": controller, "torque_limit": json.dumps(LIMIT)} if custom else {}
    if custom and case is None:  # the case from the scenario the bag names, as `par4 launch` writes it
        meta = {"scenario": "config/scenarios/case2_payload.yaml", "controller": controller,
                "torque_limit": json.dumps(LIMIT)}
    with bag.BagWriter(path, meta, chunk_bytes=16 * 1024) as w:
        for key in ("controller_state", "platform_pose", "task_reference", "fault_state", "parameter_events"):
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        ts = lambda sec: int(round(sec * 1e9))  # noqa: E731 - log time of a tick
        w.write_message("/par4/task_reference", 0, task_reference(np.arange(0, 11)))
        fault = np.zeros(len(wiring.FAULT_FIELDS))
        fault[1:5] = 1.0
        w.write_message("/par4/fault_state", 0, f64array(wiring.FAULT_LAYOUT, fault))
        later = fault.copy()
        later[0], later[2] = 2 * DURATION, 0.5  # announced ahead, in force after the run: no event
        w.write_message("/par4/fault_state", 0, f64array(wiring.FAULT_LAYOUT, later))
        code = wiring.CONTROLLER_CODES[controller]
        for k in range(IDLE):  # the controller publishes zeros before it has state and reference
            rows = np.zeros(wiring.CONTROLLER_STATE_LAYOUT.shape)
            rows[0] = [-(IDLE - k) / RATE, k, code, 0.0]
            w.write_message("/par4/controller_state", ts(0), f64array(wiring.CONTROLLER_STATE_LAYOUT, rows))
        for k in range(n):
            rows = np.zeros(wiring.CONTROLLER_STATE_LAYOUT.shape)
            rows[0] = [t[k], k + IDLE, code, 0.0]
            rows[1], rows[2], rows[3], rows[4], rows[9] = q_d[k], q[k], e[k], M.sync_errors(e[k]), tau[k]
            state = f64array(wiring.CONTROLLER_STATE_LAYOUT, rows)
            w.write_message("/par4/controller_state", ts(t[k]), state)
            w.write_message("/par4/platform_pose", ts(t[k]), pose(t[k], 0.1 * np.cos(0.2 * np.pi * t[k]),
                                                                   0.1 * np.sin(0.2 * np.pi * t[k])))
            if k == n // 4:
                fault[0], fault[1] = t[k], 0.85  # stamp field: placed on the time axis by it
                w.write_message("/par4/fault_state", ts(t[k]), f64array(wiring.FAULT_LAYOUT, fault))
            if k == n // 2:
                # a node on another clock (wall time): placed through its log time instead
                event = param_event(1.7e9 + t[k], "kp", [1.0, 2.0, 3.0, 4.0])
                w.write_message("/parameter_events", ts(t[k]), event)


def analytic_tracking_deg(controller: str) -> np.ndarray:
    return np.degrees(AMP[controller] * SCALE / np.sqrt(2))


def analytic_sync_deg(controller: str) -> np.ndarray:
    phasor = AMP[controller] * SCALE * np.exp(1j * PHASE)
    return np.degrees(np.array([abs(phasor[i] - phasor[j]) for i, j in wiring.SYNC_PAIRS]) / np.sqrt(2))


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bags")
    for ctrl in wiring.CONTROLLER_TYPES:
        write_run(root / f"c1_{ctrl}", "case1_nominal", ctrl)
    write_run(root / "case3_efficiency_loss_spd_tde", "case3_efficiency_loss", "spd_tde")
    # No metadata at all: a folder name that looks like a case is not trusted (issue 10, item 5).
    write_run(root / "case2_payload_spd", None, "spd", custom=False)
    # The scenario in its metadata names the case, whatever the folder is called.
    write_run(root / "renamed_by_hand", None, "pd")
    return root


def test_rmse_matches_analytic_values(bags):
    runs = report.analyse_bags([bags])
    assert len(runs) == 6
    for r in runs:
        np.testing.assert_allclose(r.tracking_rmse_deg, analytic_tracking_deg(r.controller), rtol=1e-9)
        np.testing.assert_allclose(r.sync_rmse_deg, analytic_sync_deg(r.controller), rtol=1e-9)
        assert r.idle_ticks == IDLE and r.metrics.samples == int(DURATION * RATE)
        np.testing.assert_allclose(r.metrics.max_tracking_error, AMP[r.controller] * SCALE, rtol=1e-3)
    by_name = {r.path.name: r for r in runs}
    bare = by_name["case2_payload_spd"]  # no metadata: case unknown, law from its controller_state codes
    assert (bare.case, bare.controller) == ("unknown", "spd")
    assert any("names no scenario" in w for w in bare.warnings)
    np.testing.assert_allclose(bare.metrics.rms_torque, np.abs(TAU) / np.sqrt(2), rtol=1e-12)
    # Its torque limit is not in the bag: saturation is not reported, rather than taken from config/.
    assert np.all(np.isnan(bare.metrics.saturation)) and np.all(np.isnan(bare.torque_limit))
    assert any("no torque_limit" in w for w in bare.warnings)
    renamed = by_name["renamed_by_hand"]
    assert (renamed.case, renamed.controller) == ("case2_payload", "pd")
    np.testing.assert_allclose(renamed.metrics.saturation, [0.5, 0.0, 0.5, 0.0])
    pd = by_name["c1_pd"]
    np.testing.assert_allclose(pd.metrics.saturation, [0.5, 0.0, 0.5, 0.0])
    assert [e.kind for e in pd.data.events] == ["fault", "parameter"]
    events = {e.kind: e for e in pd.data.events}
    assert events["fault"].label == "alpha_1=0.85" and events["fault"].t == pytest.approx(DURATION / 4)
    assert events["parameter"].label.startswith("kp: [1, 2, 3, 4]")
    assert events["parameter"].t == pytest.approx(DURATION / 2)


@pytest.fixture(scope="module")
def report_out(bags, tmp_path_factory) -> Path:
    """`par4 report` over the bags, once (its figures are most of this module's time)."""
    out = tmp_path_factory.mktemp("report") / "out"
    assert report.main([str(bags), "--out", str(out)]) == 0
    return out


def test_report_files(report_out):
    out = report_out

    with (out / "metrics.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["case", "controller", "metric", "index", "rmse_deg"]
    body = rows[1:]
    assert len(body) == 6 * 8
    keys = {(c, ctrl, m, int(i)) for c, ctrl, m, i, _ in body}
    expected_runs = [("case1_nominal", c) for c in wiring.CONTROLLER_TYPES] + [
        ("case3_efficiency_loss", "spd_tde"), ("unknown", "spd"), ("case2_payload", "pd")]
    assert keys == {(c, ctrl, m, i) for c, ctrl in expected_runs for m in ("tracking", "sync")
                    for i in range(1, 5)}
    for _case, ctrl, m, i, v in body:
        ref = analytic_tracking_deg(ctrl) if m == "tracking" else analytic_sync_deg(ctrl)
        assert float(v) == pytest.approx(ref[int(i) - 1], rel=1e-7)

    figures = sorted((out / "figures").glob("*.png"))
    assert len(figures) == 4 * 5  # per case (the bare bag's is "unknown"): joints, tracking, sync, control, xy
    for f in figures:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 1000

    text = (out / "report.md").read_text()
    for number in ("0.2493", "0.0216", "0.1781", "0.0297"):  # Tables 3-4
        assert number in text
    assert "Tables 7-8" in text and "identical" in text and "not compared" in text
    assert "alpha_1=0.85" in text and "kp: [1, 2, 3, 4]" in text
    assert "SPD-TDE < SPD < PD (paper: SPD-TDE < SPD < PD)" in text
    # The limits come from each bag, and a bag without them says so.
    assert "recorded with the run: torque limit 1 N·m" in text
    assert "the bag records no torque_limit (custom_data): saturation not reported" in text
    for f in figures:
        assert f"figures/{f.name}" in text


def test_killed_bag_is_read_from_its_flushed_chunks(bags, tmp_path):
    killed = tmp_path / "case1_nominal_pd"
    shutil.copytree(bags / "c1_pd", killed)
    (killed / "metadata.yaml").unlink()
    mcap = bag.mcap_file(killed)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # summary and half the chunks gone
    run = report.analyse_bag(killed)
    assert run.controller == "pd" and run.case == "case1_nominal"  # from the sidecar's custom data
    assert 0 < run.metrics.samples < int(DURATION * RATE)
    assert any("not closed" in w and "par4 bag repair" in w for w in run.warnings)


def test_paper_tables_flag_the_duplicate():
    assert M.PAPER_TABLES[3] == M.PAPER_TABLES[2]
    assert not M.comparable(3) and M.comparable(1) and M.comparable(2)
    assert M.paper_case("case3_efficiency_loss") == 3 and M.paper_case("nominal") is None
    assert M.PAPER_TABLES[1]["tracking"]["pd"] == [0.2493, 0.2590, 0.2393, 0.2357]


def test_without_controller_state_q_d_comes_from_the_reference(tmp_path):
    """A plant-only bag: q from /par4/joint_states (names in any order), q_d from /par4/reference."""
    T = store().types
    n, start = 400, 2.0  # samples; plan start time (s)
    t = start + np.arange(n) / RATE
    q_d = 0.2 * np.sin(t[:, None] + PHASE)
    e = errors("pd", t)
    order = [2, 0, 3, 1]  # the plant may list its joints in any order
    path = tmp_path / "case1_nominal_pd"
    with bag.BagWriter(path, {"scenario": "config/scenarios/case1_nominal.yaml", "controller": "pd"}) as w:
        for key in ("joint_states", "reference"):
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=q_d[k], velocities=np.zeros(4), accelerations=np.zeros(4), effort=np.zeros(0),
            time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=int(round(k * 5e6))))
            for k in range(n)]
        w.write_message("/par4/reference", 0, T["trajectory_msgs/msg/JointTrajectory"](
            header=_header(start), joint_names=list(wiring.JOINT_NAMES), points=points))
        for k in range(n):
            q = q_d[k] - e[k]
            w.write_message("/par4/joint_states", int(round(t[k] * 1e9)), T["sensor_msgs/msg/JointState"](
                header=_header(t[k]), name=[wiring.JOINT_NAMES[j] for j in order],
                position=q[order], velocity=np.zeros(4), effort=np.zeros(4)))
    run = report.analyse_bag(path)
    assert (run.case, run.controller) == ("case1_nominal", "pd")
    assert any("no controller_state" in w for w in run.warnings)
    e_rec = run.data.e
    np.testing.assert_allclose(e_rec, e, atol=1e-12)


# sha256 of report.md and metrics.csv from the bags above, made by the report before its split into
# decode / align / compute / tables / plots (main 874bd14): the split changed no byte of either.
# The report's bytes for the bags above; they change only on purpose (last: issue 10 item 5, the
# case and limits from each bag's metadata, 2026-12-21).
REPORT_DIGESTS = {"report.md": "9c2885a9b859d927acc4b3371a193d1fa7410c4d47dcee58178101d716bd619c",
                  "metrics.csv": "ab25c8967ebadaee829574cc0dd838da7f60a9648f94fe66b1357a3e0db175c3"}


def test_report_bytes_are_pinned(report_out):
    import hashlib

    got = {name: hashlib.sha256((report_out / name).read_bytes()).hexdigest() for name in REPORT_DIGESTS}
    assert got == REPORT_DIGESTS


def test_report_is_split_by_concern_and_decodes_joint_states_through_convert():
    """Small modules, one concern each; joint states go through convert.joint_arrays (the nodes' own
    mapping of names to JOINT_NAMES order), not a copy of it."""
    import inspect

    from par4_msgs_py import convert
    from par4_tools.report import align, compute, decode, model, pipeline, plots, tables

    for module in (align, compute, decode, model, pipeline, plots, tables):
        assert len(inspect.getsource(module).splitlines()) <= 200, module.__name__
    assert align.joint_arrays is convert.joint_arrays
    assert set(decode.DECODERS) | {decode.TOPIC["joint_states"]} == set(decode.READ_TOPICS)


def test_the_hot_streams_are_read_in_place_as_the_typestore_reads_them():
    from par4_msgs_py.wiring import BASE_FRAME, CONTROLLER_STATE_LAYOUT
    from par4_tools import bag
    from par4_tools.report import fixed

    store, rng = bag.typestore(), np.random.default_rng(5)
    cs_type, pose_type = "std_msgs/msg/Float64MultiArray", "geometry_msgs/msg/PoseStamped"
    tpl_cs = store.deserialize_cdr(fixed._CS.template, cs_type)
    for _ in range(10):
        tpl_cs.data = rng.normal(size=CONTROLLER_STATE_LAYOUT.size)
        m = bag.RawMessage(fixed.TOPIC["controller_state"], cs_type, 0, bag.serialize(tpl_cs, cs_type))
        assert fixed.read_fixed(m).tobytes() == store.deserialize_cdr(m.data, cs_type).data.tobytes()
    plain = store.types[cs_type](layout=store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                                 data=np.zeros(CONTROLLER_STATE_LAYOUT.size))
    assert fixed.read_fixed(bag.RawMessage(fixed.TOPIC["controller_state"], cs_type, 0,
                                           bag.serialize(plain, cs_type))) is None  # another layout: typestore
    pose = store.deserialize_cdr(fixed._POSE.template, pose_type)
    for frame in (BASE_FRAME, "world"):
        pose.header.frame_id, pose.header.stamp.sec = frame, int(rng.integers(1, 100))
        pose.pose.position.x, pose.pose.position.y = rng.normal(size=2)
        m = bag.RawMessage(fixed.TOPIC["platform_pose"], pose_type, 0, bag.serialize(pose, pose_type))
        got = fixed.read_fixed(m)
        stamp = pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9
        assert got == ((stamp, pose.pose.position.x, pose.pose.position.y) if frame == BASE_FRAME else None)


def test_figures_end_with_the_path_so_identical_runs_give_identical_figures(tmp_path):
    """A lockstep run goes on past its path until the launcher has stopped it, for a number of
    ticks that varies from run to run; the figures stop at the path's end, so what comes after
    (here: different values on each side) leaves every figure's bytes as they were, while a
    change inside the path does not."""
    from par4_tools.report.model import Event, RunData, RunMetrics
    from par4_tools.report.plots import FIGURES, draw_figure

    def run(tail: int, seed: int, bump: float = 0.0) -> RunMetrics:
        t = np.round(np.arange(-100, 401 + tail) * 0.005, 9)  # the path is 0..2 s
        rng = np.random.default_rng(seed)
        q_d = np.sin(np.outer(t, [1.0, 2.0, 3.0, 4.0]))
        q = q_d + 0.01 * np.cos(np.outer(t, [1.0, 1.5, 2.0, 2.5]))
        q[t > 2.0 + 1e-9] += rng.normal(size=(int((t > 2.0 + 1e-9).sum()), 4))  # the tail differs
        q[200] += bump
        data = RunData(t=t, q_d=q_d, q=q, tau=3 * q, codes=np.zeros(t.size), path_xy=0.1 * q[:, :2], path_t=t,
                       ref_xy=0.1 * q_d[t <= 2.0 + 1e-9, :2], window=(0.0, 2.0),  # the plan: the same
                       events=[Event(1.0, "alpha_1=0.8", "fault"), *([Event(2.3, "kp: [1]", "parameter")] * tail)])
        return RunMetrics(tmp_path / f"bag{seed}", "case1_nominal", "spd_tde", {}, data, None, np.full(4, 10.0))

    def figures(group: list[RunMetrics], name: str) -> dict[str, bytes]:
        return {kind: draw_figure(("case1_nominal", group, tmp_path / name, kind)).read_bytes() for kind in FIGURES}

    short, long_ = figures([run(0, 1)], "short"), figures([run(300, 2)], "long")
    assert short == long_
    changed = figures([run(0, 1, bump=0.5)], "changed")
    assert all(changed[k] != short[k] for k in ("joints", "tracking_error", "control", "xy"))
