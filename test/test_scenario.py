"""Scenario files: the three case studies, and malformed files refused with file, line and reason."""

import pytest

from par4_control.config import CONFIG_DIR
from par4_msgs_py.wiring import FAULT_FIELDS, FAULT_SPEC
from par4_sim import scenario
from par4_sim.faults import FaultState
from par4_sim.scenario import ScenarioError

SCEN = CONFIG_DIR / "scenarios"


def test_case_studies_match_the_paper():
    assert scenario.load(SCEN / "case1_nominal.yaml").state_at(40.0) == FaultState()
    assert scenario.load(SCEN / "case2_payload.yaml").state_at(0.0).payload_mass == 2.0
    c3 = scenario.load(SCEN / "case3_efficiency_loss.yaml")
    alphas = lambda t: list(c3.state_at(t).alpha)  # noqa: E731
    assert alphas(9.99) == [1, 1, 1, 1]
    assert alphas(10.0) == [0.85, 1, 1, 1]
    assert alphas(15.0) == [0.85, 1, 0.8, 1]
    assert alphas(20.0) == [0.85, 0.75, 0.8, 1]
    assert alphas(30.0) == [0.85, 0.75, 0.8, 0.7]


def test_every_shipped_scenario_loads():
    for path in SCEN.glob("*.yaml"):
        assert scenario.load(path).name


BODY = "fault_injector:\n  ros__parameters:\n    scenario:\n"


@pytest.mark.parametrize(
    "text, line, words",
    [
        (BODY + "      initial: {alpha_1: 1.5}\n", 4, "outside"),
        (BODY + "      initial: {alpah_1: 0.5}\n", 4, "unknown fault field"),
        (BODY + "      events:\n        time: [1.0, 2.0]\n        field: [alpha_1]\n        value: [0.9]\n", 5,
         "differ in length"),
        (BODY + "      events:\n        time: [1.0]\n        field: [alpha_1]\n        value: [nope]\n", 7,
         "finite number"),
        (BODY + "      events:\n        time: [-1.0]\n        field: [alpha_1]\n        value: [0.9]\n", 5, ">= 0"),
        (BODY + "      initial: {payload_mass: 2.0\n", 5, "not valid YAML"),
        ("plant:\n  ros__parameters: {}\n", 1, "expected fault_injector"),
        (BODY + "      colour: red\n", 4, "unknown key"),
    ],
)
def test_malformed_files_are_refused_with_file_line_and_reason(tmp_path, text, line, words):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        scenario.load(path)
    assert str(err.value).startswith(f"{path}:{line}:"), str(err.value)
    assert words in str(err.value)


def _accepted_by_scenario(tmp_path, name: str, value: float) -> bool:
    path = tmp_path / "one.yaml"
    path.write_text(BODY + f"      initial: {{{name}: {value!r}}}\n")
    try:
        scenario.load(path)
    except ScenarioError:
        return False
    return True


def _accepted_by_fault_state(name: str, value: float) -> bool:
    try:
        FaultState(**{name: value})
    except ValueError:
        return False
    return True


@pytest.mark.parametrize("name, value", [
    ("command_delay_steps", 50), ("command_delay_steps", 100), ("command_delay_steps", 101),
    ("command_delay_steps", 2.5), ("alpha_1", 1e-4), ("alpha_1", 0.0), ("alpha_2", 1.0), ("alpha_3", 1.01),
    ("force_x", 1000.0), ("torque_z", -300.0), ("payload_mass", 25.0), ("payload_mass", -0.1),
    ("mass_scale", 0.05), ("mass_scale", 0.0), ("friction_scale", 0.0), ("sensor_noise_std", 0.2),
    ("encoder_dropout", 1.0), ("encoder_dropout", 1.1),
])
def test_scenario_files_and_fault_states_share_one_validation(tmp_path, name, value):
    """A value a scenario file may set is exactly one the plant accepts in a fault state (on the
    topic or offline): one set of limits, the plant's (par4_sim.faults)."""
    assert _accepted_by_scenario(tmp_path, name, value) == _accepted_by_fault_state(name, value)


def test_fault_fields_are_stated_once():
    """The wire layout, the state's fields and their nominal values all come from FAULT_SPEC."""
    assert FAULT_FIELDS == ("stamp", *(f.name for f in FAULT_SPEC))
    nominal = FaultState()
    assert nominal.to_array(0.0).tolist() == [0.0, *(f.nominal for f in FAULT_SPEC)]
    assert nominal.as_dict() == {f.name: f.nominal for f in FAULT_SPEC}


def test_one_schedule_for_the_injector_and_the_offline_simulator():
    c3 = scenario.load(SCEN / "case3_efficiency_loss.yaml")
    sched = c3.schedule(t0=1.5)
    assert [stamp for stamp, _ in sched] == [0.0, 11.5, 16.5, 21.5, 31.5]
    assert sched[0][1] == FaultState() and sched[-1][1] == FaultState(alpha=(0.85, 0.75, 0.8, 0.7))
    assert c3.in_force(14.0) == (10.0, FaultState(alpha=(0.85, 1, 1, 1)))
    assert c3.in_force(5.0) == (None, FaultState())
