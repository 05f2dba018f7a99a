"""Self-describing FMUs: metadata with a reproducible date, a unit on every Real, element order and corner
names, bounds on inputs, documentation/index.html generated from the variable table, reproducible archives."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import zipfile

import pytest

from pcwmodel import __version__
from pcwmodel.fmu import build as fmu_build
from pcwmodel.fmu.variables import MODELS

NAMES = tuple(MODELS)
pytestmark = pytest.mark.fmu_build  # builds FMUs itself: runs after the session's background FMU build


@pytest.fixture(scope="module")
def built(session_once, monkeypatch_module):
    """Two independent builds of the same sources (whose archives must be byte-identical), made once per test
    session (conftest.session_once) whichever xdist worker asks first."""

    def make(root):
        monkeypatch_module.setenv("SOURCE_DATE_EPOCH", "1767312000")  # 2026-01-02T00:00:00Z
        try:
            for k in (0, 1):
                fmu_build.build_fmus(root / f"fmus_describe{k}", platforms=["x86_64-linux"])
        finally:
            monkeypatch_module.delenv("SOURCE_DATE_EPOCH")

    root = session_once("fmus-describe", make)
    return [root / f"fmus_describe{k}" for k in (0, 1)]


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _md(built, version, name):
    with zipfile.ZipFile(built[0] / f"fmi{version}" / f"{name}.fmu") as zf:
        return ET.fromstring(zf.read("modelDescription.xml")), zf.namelist(), zf


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_metadata_and_a_reproducible_generation_date(built, name, version):
    root, _, _ = _md(built, version, name)
    assert root.get("version") == __version__ and root.get("license") == "Apache-2.0"
    assert root.get("author") and "Copyright" in root.get("copyright")
    assert root.get("generationDateAndTime") == "2026-01-02T00:00:00Z"


@pytest.mark.parametrize("name", NAMES)
def test_the_same_sources_give_byte_identical_archives(built, name):
    for version in (2, 3):
        a = (built[0] / f"fmi{version}" / f"{name}.fmu").read_bytes()
        assert a == (built[1] / f"fmi{version}" / f"{name}.fmu").read_bytes()
    assert (built[0] / "PCWSystem.ssp").read_bytes() == (built[1] / "PCWSystem.ssp").read_bytes()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_every_real_has_a_declared_unit(built, name, version):
    root, _, _ = _md(built, version, name)
    declared = {u.get("name") for u in root.iterfind("UnitDefinitions/Unit")}
    tag = "Real" if version == 2 else "Float64"
    reals = list(root.iter(tag))
    assert reals and all(r.get("unit") in declared for r in reals), [r.attrib for r in reals if not r.get("unit")]
    if name == "PCWController":
        assert "rad/s2" in declared  # accel_desired's angular element


def test_fmi3_mixed_unit_arrays_are_named_scalars_on_the_fmi2_references(built):
    fmi3, _, _ = _md(built, 3, "PCWBase")
    fmi2, _, _ = _md(built, 2, "PCWBase")
    v3 = {v.get("name"): v for v in fmi3.find("ModelVariables")}
    v2 = {v.get("name"): v for v in fmi2.iter("ScalarVariable")}
    assert "pose" not in v3
    for k, (comp, unit) in enumerate(zip(("X", "Y", "Theta"), ("m", "m", "rad"))):
        scalar = v3[f"pose.{comp}"]
        assert scalar.get("unit") == unit and scalar.find("Dimension") is None
        assert scalar.get("valueReference") == v2[f"pose[{k + 1}]"].get("valueReference")
        assert v2[f"pose[{k + 1}]"].find("Real").get("unit") == unit


def test_array_descriptions_name_the_element_order(built):
    fmi3, _, _ = _md(built, 3, "PCWBase")
    v3 = {v.get("name"): v for v in fmi3.find("ModelVariables")}
    assert ("steer_FL, drive_FL, steer_RL, drive_RL, steer_RR, drive_RR, steer_FR, drive_FR"
            in v3["tau"].get("description"))
    assert "FL, RL, RR, FR" in v3["normal_load"].get("description")
    fmi2, _, _ = _md(built, 2, "PCWBase")
    v2 = {v.get("name"): v for v in fmi2.iter("ScalarVariable")}
    assert "(drive_RL)" in v2["tau[4]"].get("description")


def test_controller_inputs_carry_their_plausibility_bounds_and_the_scenario_trap(built):
    fmi3, _, _ = _md(built, 3, "PCWController")
    v3 = {v.get("name"): v for v in fmi3.find("ModelVariables")}
    jm = v3["joint_position_measured"]
    assert float(jm.get("min")) == -1e7 and float(jm.get("max")) == 1e7
    assert float(v3["drive_velocity"].get("max")) == 1e4
    assert "IGNORE the inputs pose_desired" in v3["use_scenario"].get("description")
    assert float(v3["control_period"].get("min")) == 0.001 and float(v3["control_period"].get("max")) == 0.064


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_documentation_lists_every_variable_and_the_conventions(built, name, version):
    root, names, _ = _md(built, version, name)
    with zipfile.ZipFile(built[0] / f"fmi{version}" / f"{name}.fmu") as zf:
        html = zf.read("documentation/index.html").decode()
    for v in root.find("ModelVariables"):
        var = v.get("name")
        base = re.sub(r"\[\d+\]$", "", var)
        assert base in html, var
    for text in ("FL, RL, RR, FR", "steer_FL, drive_FL", "clockwise", "ICAR 2005", "Timing",
                 MODELS[name]().guid):
        assert text in html, text
    if name in ("PCWBase", "PCWController"):
        assert "PCWController.joint_position_measured" in html and "use_scenario" in html
