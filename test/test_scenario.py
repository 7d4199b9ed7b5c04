"""Scenario files: the three case studies, and malformed files refused with file, line and reason."""

import pytest

from par4_control.config import CONFIG_DIR
from par4_sim import scenario
from par4_sim.scenario import ScenarioError

SCEN = CONFIG_DIR / "scenarios"


def test_case_studies_match_the_paper():
    assert scenario.load(SCEN / "case1_nominal.yaml").state_at(40.0) == scenario.NOMINAL
    assert scenario.load(SCEN / "case2_payload.yaml").state_at(0.0)["payload_mass"] == 2.0
    c3 = scenario.load(SCEN / "case3_efficiency_loss.yaml")
    alphas = lambda t: [c3.state_at(t)[f"alpha_{i}"] for i in range(1, 5)]  # noqa: E731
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
