"""The PCWBase FMU (FMI 2.0 and 3.0 co-simulation): validation, simulation in fmpy, agreement with the Python
plant, FMU state across processes, call-sequence and bad-input handling, and the shipped sources.

The FMUs are built once per session with `pcw fmu build` (CMake and a C compiler).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import fmpy  # the test extra (pip install -e '.[test]') installs it
import numpy as np
import pytest

from pcwmodel import Robot
from pcwmodel.fmu import build as fmu_build
from pcwmodel.fmu.describe import c_header, model_description_fmi2, model_description_fmi3
from pcwmodel.fmu.slave import Slave
from pcwmodel.fmu.variables import pcwbase
from pcwmodel.plant import Plant

REPO = Path(__file__).resolve().parents[1]
H = 1e-3          # the plant step
PERIOD = 0.004    # communication step of the replay tests (a control period)
PHI0 = np.array([0.3, -0.2, 0.1, 0.5])
POSE0 = np.array([0.1, -0.2, 0.3])


@pytest.fixture(scope="session")
def fmus(default_fmus):
    _, paths = default_fmus  # built once per session (conftest.shared_fmus)
    return {int(p.parent.name[-1]): p for p in paths if p.stem == "PCWBase"}


@pytest.fixture(scope="session")
def torques():
    """Joint torques (interleaved, N m) that vary every control period: a sum of sines per joint, with
    steps in sign and a few periods beyond the torque limit (saturation)."""
    rng = np.random.default_rng(7)
    t = np.arange(500) * PERIOD
    freq = rng.uniform(0.3, 3.0, 8)
    amp = np.array([1.5, 3.0] * 4)
    tau = amp * np.sin(2 * np.pi * freq * t[:, None] + rng.uniform(0, 2 * np.pi, 8))
    tau[200:210] *= 8.0  # beyond the 15 N m limit for a moment
    return tau


def fmi3_columns(result, name):
    """An FMI 3 result's array column, or the named scalars (pose.X, pose.Y, pose.Theta) of a mixed-unit one."""
    if name in result.dtype.names:
        return np.asarray(result[name])
    return np.column_stack([result[n] for n in result.dtype.names if n.startswith(name + ".")])


def _python_reference(tau):
    """pcwmodel.plant (the default robot: statics loads) after every communication step: pose, twist, q, qd
    (interleaved), and the last plant step's contact forces and normal loads."""
    plant = Plant(Robot.default(), H)
    state = plant.initial_state(pose=POSE0, phi=PHI0)
    rows = []
    for k in range(tau.shape[0]):
        for _ in range(int(round(PERIOD / H))):
            state, info = plant.step(state, tau[k])
        n = 4
        q = np.empty(8)
        q[0::2], q[1::2] = state.q[3:3 + n], state.q[3 + n:]
        u = np.empty(8)
        u[0::2], u[1::2] = state.u[3:3 + n], state.u[3 + n:]
        rows.append(np.concatenate([state.q[:3], state.u[:3], q, u, info.contact_force.ravel(), info.normal_load]))
    return np.array(rows)


def _run(slave: Slave, tau, start=0, contact=False):
    rows = []
    for k in range(start, tau.shape[0]):
        slave.set("tau", tau[k])
        slave.step(PERIOD)
        names = ("pose", "twist", "q", "qd") + (("contact_force", "normal_load") if contact else ())
        rows.append(np.concatenate([slave.get(name) for name in names]))
    return np.array(rows)


def _started(path, **kw) -> Slave:
    s = Slave(path, **kw)
    s.initialize({"initial_pose": POSE0, "initial_steer": PHI0})
    return s


# --- the generated descriptions ------------------------------------------------------------------------------
def test_fmpy_validate_reports_no_problem(fmus):
    from fmpy.validation import validate_fmu

    for version, path in fmus.items():
        assert validate_fmu(str(path)) == [], f"FMI {version}"


def test_fmi2_scalars_fmi3_arrays_and_c_enum_come_from_one_table(tmp_path):
    model = pcwbase()
    (tmp_path / "md2.xml").write_text(model_description_fmi2(model))
    (tmp_path / "md3.xml").write_text(model_description_fmi3(model))
    md2 = fmpy.read_model_description(str(tmp_path / "md2.xml"), validate=False)
    md3 = fmpy.read_model_description(str(tmp_path / "md3.xml"), validate=False)
    header = c_header(model)
    scal = {v.name: (v.valueReference, v.unit) for v in md2.modelVariables}
    arr = {v.name: (v.valueReference, int(v.dimensions[0].start) if v.dimensions else 1, v.unit)
           for v in md3.modelVariables}
    enum = {n: int(vr) for n, vr in re.findall(r"PCWBase_vr_(\w+) = (\d+),", header)}
    assert arr["tau"][:2] == (enum["tau"], 8) and arr["q"][1] == 8
    # a mixed-unit array is FMI 3 scalars on the FMI 2 elements' references, each with its element's unit
    assert [arr[f"pose.{c}"][0] for c in ("X", "Y", "Theta")] == [scal[f"pose[{k}]"][0] for k in (1, 2, 3)]
    assert [arr[f"pose.{c}"][2] for c in ("X", "Y", "Theta")] == ["m", "m", "rad"]
    assert len(scal) == sum(count for _, count, _ in arr.values())
    for name, (vr, count, unit) in arr.items():
        if "." in name and name.split(".")[0] in ("pose", "twist", "initial_pose", "initial_twist"):
            base, comp = name.split(".")
            assert enum[base] <= vr < enum[base] + 3
            continue
        if count == 1 and name in scal:
            assert scal[name][0] == vr
        else:  # FMI 2 element k (1-based) has the FMI 3 array's reference + k - 1, and the same unit
            assert [scal[f"{name}[{k}]"][0] for k in range(1, count + 1)] == list(range(vr, vr + count)), name
            if unit is not None:
                assert {scal[f"{name}[{k}]"][1] for k in range(1, count + 1)} == {unit}, name
        assert enum[name.replace(".", "_")] == vr
    md3 = model_description_fmi3(model)
    md2 = model_description_fmi2(model)
    # Every robot field is a parameter, with the unit its key names.
    for key in ("chassis.mass_kg", "geometry.wheel_radius_m", "joint_friction.steer_viscous_nms"):
        assert f'name="{key}"' in md3
    assert re.search(r'name="chassis.mass_kg"[^>]*unit="kg"', md3)
    assert re.search(r'name="geometry.steer_axis_angle_deg\[1\]"[^>]*>\s*<Real unit="deg"', md2)
    assert re.search(r'name="q\[1\]"[^>]*>\s*<Real unit="rad" displayUnit="deg"', md2)


def test_capability_flags(fmus):
    for version, path in fmus.items():
        md = fmpy.read_model_description(str(path))
        cs = md.coSimulation
        assert cs.canHandleVariableCommunicationStepSize and cs.canGetAndSetFMUstate and cs.canSerializeFMUstate


# --- simulation ------------------------------------------------------------------------------------------------
def test_ten_seconds_in_fmpy_identical_in_fmi2_and_fmi3(fmus):
    """simulate_fmu for 10 s under a constant drive torque with the wheels aligned: the base rolls (speed
    r * wheel rate), the weight is carried, slip only dissipates, and both FMI versions agree exactly."""
    robot = Robot.default()
    tau = np.array([0.0, 1.0] * 4)
    aligned = robot.beta.tolist()  # psi_i = beta_i - phi_i = 0: every wheel rolls along x of B
    t = np.array([0.0, 10.0])
    inputs = {
        2: np.array([(ti, *tau) for ti in t], dtype=[("time", float)] + [(f"tau[{k + 1}]", float) for k in range(8)]),
        3: np.array([(ti, tau) for ti in t], dtype=[("time", float), ("tau", float, (8,))]),
    }
    starts = {2: {f"initial_steer[{k + 1}]": a for k, a in enumerate(aligned)}, 3: {"initial_steer": aligned}}
    results = {}
    for version, path in fmus.items():
        results[version] = fmpy.simulate_fmu(str(path), stop_time=10.0, step_size=0.01, output_interval=0.01,
                                             input=inputs[version], start_values=starts[version])
    r2, r3 = results[2], results[3]
    assert len(r3) == 1001 and r3["time"][-1] == pytest.approx(10.0)
    for name, size in (("pose", 3), ("twist", 3), ("q", 8), ("qd", 8), ("normal_load", 4), ("slip_speed", 4)):
        np.testing.assert_array_equal(np.column_stack([r2[f"{name}[{k}]"] for k in range(1, size + 1)]),
                                      fmi3_columns(r3, name), err_msg=name)
    np.testing.assert_array_equal(r2["slip_energy"], r3["slip_energy"])
    twist, pose = fmi3_columns(r3, "twist"), fmi3_columns(r3, "pose")
    speed = np.hypot(twist[-1, 0], twist[-1, 1])
    assert abs(pose[-1, 0]) > 1.0  # the base rolled
    np.testing.assert_allclose(speed, robot.r[0] * np.abs(r3["qd"][-1, 1::2]).mean(), rtol=0.02)
    assert np.all(np.diff(r3["slip_energy"]) >= 0)
    np.testing.assert_allclose(r3["normal_load"].sum(axis=1), robot.total_mass * robot.gravity, rtol=1e-12)


@pytest.mark.parametrize("version", [2, 3])
def test_matches_python_plant_under_recorded_torques(fmus, torques, version):
    """PCWBase sub-stepping at 1 ms under torques held for 4 ms follows pcwmodel.plant to 1e-9."""
    ref = _python_reference(torques)
    slave = _started(fmus[version])
    got = _run(slave, torques, contact=True)
    slave.free()
    assert np.abs(ref[:, 6:14]).max() > 0.05  # the joints moved
    assert np.ptp(ref[:, 30:34]) > 1.0  # the loads moved with the steer angles and the acceleration
    np.testing.assert_allclose(got[:, :22], ref[:, :22], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[:, 22:], ref[:, 22:], rtol=1e-9, atol=1e-7)  # N: forces of ~100 N


def test_encoder_counts_quantise_the_joint_angles(fmus, torques):
    slave = _started(fmus[2])
    _run(slave, torques[:100])
    q, counts = slave.get("q"), slave.get("encoder")
    per_rad = Robot.default().counts_per_joint_rev / (2 * np.pi)
    assert np.all(np.abs(counts - q * per_rad) <= 0.5 + 1e-9)
    assert np.any(counts != 0)
    slave.free()


def test_variable_step_sizes_equal_fixed_steps(fmus, torques):
    """Communication steps of 1, 2, 5 and 10 ms under the same held torque give the same plant path."""
    a, b = _started(fmus[3]), _started(fmus[3])
    tau = torques[0]
    a.set("tau", tau)
    b.set("tau", tau)
    for h in (0.001, 0.002, 0.005, 0.01):
        a.step(h)
        for _ in range(int(round(h / H))):
            b.step(H)
    np.testing.assert_array_equal(a.get("q"), b.get("q"))
    assert a.get("time")[0] == pytest.approx(0.018, abs=1e-15)


# --- FMU state ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version", [2, 3])
def test_get_set_and_serialized_state_replay_identically(fmus, torques, version):
    slave = _started(fmus[version])
    _run(slave, torques[:100])
    state = slave.get_state()
    t_saved = slave.time
    first = _run(slave, torques[:150], start=100)
    slave.set_state(state)
    slave.time = t_saved
    np.testing.assert_array_equal(_run(slave, torques[:150], start=100), first)
    blob = slave.serialize(state)
    assert blob[:4] == b"PCWS"
    restored = slave.deserialize(blob)
    slave.set_state(restored)
    slave.time = t_saved
    np.testing.assert_array_equal(_run(slave, torques[:150], start=100), first)
    slave.free_state(state)
    slave.free_state(restored)
    slave.free()


_CHILD = textwrap.dedent("""
    import json, sys
    import numpy as np
    from pcwmodel.fmu.slave import Slave
    path, blob_file, tau_file, t0 = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    s = Slave(path, instance_name="elsewhere")
    s.initialize()  # a fresh instance with default parameters: everything comes from the blob
    s.set_state(s.deserialize(open(blob_file, "rb").read()))
    s.time = t0
    rows = []
    for tau in np.load(tau_file):
        s.set("tau", tau)
        s.step(0.004)
        rows.append([float(x).hex() for x in np.concatenate([s.get("pose"), s.get("q"), s.get("qd")])])
    print(json.dumps(rows))
""")


@pytest.mark.parametrize("version", [2, 3])
def test_serialized_state_continues_identically_in_another_process(fmus, torques, tmp_path, version):
    slave = _started(fmus[version])
    _run(slave, torques[:100])
    state = slave.get_state()
    (tmp_path / "state.bin").write_bytes(slave.serialize(state))
    np.save(tmp_path / "tau.npy", torques[100:160])
    t0 = slave.time
    here = [[float(x).hex() for x in np.concatenate([r[0:3], r[6:14], r[14:22]])]
            for r in _run(slave, torques[:160], start=100)]
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(fmus[version]), str(tmp_path / "state.bin"),
                           str(tmp_path / "tau.npy"), repr(t0)], capture_output=True, text=True,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"}, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == here
    slave.free()


@pytest.mark.parametrize("damage", ["flip", "truncate", "magic", "empty"])
def test_damaged_state_blobs_are_rejected_with_a_message(fmus, damage):
    slave = _started(fmus[2])
    slave.step(0.01)
    blob = bytearray(slave.serialize(slave.get_state()))
    if damage == "flip":
        blob[len(blob) // 2] ^= 0x40
    elif damage == "truncate":
        blob = blob[:-9]
    elif damage == "magic":
        blob[0:4] = b"XXXX"
    else:
        blob = bytearray(b"\0" * 8)
    with pytest.raises(Exception):
        slave.deserialize(bytes(blob))
    expect = {"flip": "CRC-32", "truncate": "truncated", "magic": "no \"PCWS\" header", "empty": "PCWS"}[damage]
    assert expect in slave.log_text()
    slave.free()


@pytest.mark.parametrize("version", [2, 3])
def test_reset_and_reinitialisation_repeat_the_run(fmus, torques, version):
    slave = _started(fmus[version])
    first = _run(slave, torques[:50])
    slave.reset()
    slave.initialize({"initial_pose": POSE0, "initial_steer": PHI0})
    np.testing.assert_array_equal(_run(slave, torques[:50]), first)
    slave.free()


# --- call sequence and bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("version", [2, 3])
def test_do_step_before_initialisation_is_an_error_not_a_crash(fmus, version):
    from fmpy.fmi1 import FMICallException

    slave = Slave(fmus[version])
    with pytest.raises(FMICallException) as info:
        slave.fmu.doStep(0.0, 0.001)
    assert info.value.status == 3  # fmi2Error / fmi3Error
    assert "DoStep: illegal call sequence" in slave.log_text()
    slave.reset()  # allowed after an error: the instance is usable again
    slave.initialize()
    slave.step(0.001)
    slave.free()


@pytest.mark.parametrize("version", [2, 3])
def test_nan_mass_is_rejected_at_initialisation_naming_the_parameter(fmus, version):
    from fmpy.fmi1 import FMICallException

    slave = Slave(fmus[version])
    with pytest.raises(FMICallException):
        slave.initialize({"chassis.mass_kg": float("nan")})
    assert "parameter chassis.mass_kg = nan" in slave.log_text()
    slave.free()


@pytest.mark.parametrize("parameters, text", [
    ({"geometry.caster_offset_m": [0.04, 0.0, 0.04, 0.04]}, "parameter geometry.caster_offset_m[2] = 0: must be > 0"),
    ({"geometry.wheel_radius_m": [0.075, 0.075, -0.075, 0.075]},
     "parameter geometry.wheel_radius_m[3] = -0.075: must be > 0"),
    ({"sensing.encoder_counts_per_motor_rev": 0}, "parameter sensing.encoder_counts_per_motor_rev = 0: must be >= 1"),
    ({"geometry.steer_axis_angle_deg": [0.0, 0.0, 180.0, 180.0]}, "geometry: steer axes are colinear"),
    ({"initial_pose": [0.0, float("inf"), 0.0]}, "parameter initial_pose.Y = inf: must be a finite number"),
])
def test_invalid_parameters_are_rejected_naming_the_element(fmus, parameters, text):
    from fmpy.fmi1 import FMICallException

    slave = Slave(fmus[2])
    with pytest.raises(FMICallException):
        slave.initialize(parameters)
    assert text in slave.log_text()
    slave.free()


@pytest.mark.parametrize("h, text", [(0.0, "communicationStepSize = 0 s: must be a positive"),
                                     (-0.004, "communicationStepSize = -0.004 s: must be a positive"),
                                     (float("nan"), "communicationStepSize = nan s: must be a positive"),
                                     (1e9, "communicationStepSize = 1e+09 s: at most 100000 s per doStep")])
def test_bad_communication_steps_are_errors_naming_the_value(fmus, h, text):
    from fmpy.fmi1 import FMICallException

    slave = _started(fmus[3])
    with pytest.raises(FMICallException):
        slave.fmu.doStep(0.0, h)
    assert text in slave.log_text()
    slave.free()


def test_wrong_communication_point_and_nan_torque_are_errors(fmus):
    from fmpy.fmi1 import FMICallException

    slave = _started(fmus[2])
    with pytest.raises(FMICallException):
        slave.fmu.doStep(0.5, 0.001)
    assert "currentCommunicationPoint = 0.5 s is not the FMU's time 0 s" in slave.log_text()
    slave.reset()
    slave.initialize()
    slave.set("tau", [0, 0, float("nan"), 0, 0, 0, 0, 0])
    with pytest.raises(FMICallException):
        slave.step(0.001)
    assert "input tau[3] = nan" in slave.log_text()
    slave.reset()
    slave.initialize()
    slave.set("tau", [0, 0, 0, 0, 0, 0, 0, -float("inf")])
    with pytest.raises(FMICallException):
        slave.step(0.001)
    assert "input tau[8] = -inf" in slave.log_text()
    slave.free()


def test_unknown_load_model_is_rejected_naming_the_parameter(fmus):
    from fmpy.fmi1 import FMICallException

    slave = Slave(fmus[3])
    with pytest.raises(FMICallException):
        slave.initialize({"contact.normal_load_model": "springs"})
    assert 'parameter contact.normal_load_model = "springs": not one of' in slave.log_text()
    slave.free()


def test_parameters_cannot_change_after_initialisation(fmus):
    from fmpy.fmi1 import FMICallException

    slave = _started(fmus[3])
    with pytest.raises(FMICallException):
        slave.set("chassis.mass_kg", 50.0)
    assert "parameter chassis.mass_kg is fixed" in slave.log_text()
    slave.free()


# --- packaging ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version", [2, 3])
def test_fmus_carry_sources_that_compile_to_the_same_model(fmus, torques, tmp_path, version):
    """The sources/ of each FMU build a binary (here with plain cc, flags of our choosing) that reproduces
    the shipped one: what another platform does with a source FMU."""
    import shutil

    platform = {2: "linux64", 3: "x86_64-linux"}[version]
    with zipfile.ZipFile(fmus[version]) as zf:
        zf.extractall(tmp_path / "fmu")
        names = zf.namelist()
    assert f"binaries/{platform}/PCWBase.so" in names
    src = tmp_path / "fmu" / "sources"
    if version == 2:  # FMI 2 lists the files in modelDescription.xml
        text = (tmp_path / "fmu" / "modelDescription.xml").read_text()
        files = [src / f for f in re.findall(r'<File name="([^"]+)"', text)]
    else:  # FMI 3: sources/buildDescription.xml
        text = (src / "buildDescription.xml").read_text()
        assert 'language="C99"' in text
        files = [src / f for f in re.findall(r'<SourceFile name="([^"]+)"', text)]
    assert sorted(files) == sorted(src.glob("*.c"))
    lib = tmp_path / "fmu" / "binaries" / platform / "PCWBase.so"
    shipped = _run(_started(fmus[version]), torques[:50])
    cc = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([cc, "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib), *map(str, files), "-lm"],
                   check=True, cwd=src, capture_output=True)
    rebuilt = _run(_started(fmus[version], unzip_dir=str(tmp_path / "fmu")), torques[:50])
    np.testing.assert_allclose(rebuilt, shipped, rtol=0, atol=1e-12)


def test_missing_cmake_gives_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setattr(fmu_build.shutil, "which", lambda name: None)
    with pytest.raises(fmu_build.BuildError) as info:
        fmu_build.build_fmus(tmp_path, platforms=["native"])
    message = str(info.value)
    assert "\n" not in message and "install" in message and "cmake" in message.lower()


def test_missing_sources_give_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setattr(fmu_build, "FMU_SRC", tmp_path / "nowhere")
    with pytest.raises(fmu_build.BuildError) as info:
        fmu_build.build_fmus(tmp_path / "out")
    assert "\n" not in str(info.value) and "clone of the repository" in str(info.value)


def test_cli_command_is_registered():
    import argparse

    parser = argparse.ArgumentParser()
    fmu_build.add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["fmu", "build", "--out", "somewhere"])
    assert args.out == "somewhere" and args.func is fmu_build.cmd_fmu_build


def test_reference_model_never_imports_fmpy():
    offenders = [p.relative_to(REPO).as_posix() for p in (REPO / "pcwmodel").rglob("*.py")
                 if "fmu" not in p.relative_to(REPO / "pcwmodel").parts and "fmpy" in p.read_text()]
    assert offenders == []


# --- an importer that is not fmpy -----------------------------------------------------------------------------
@pytest.fixture(scope="session")
def c_importer(tmp_path_factory):
    """fmu_src/fmi/tools/fmu_run.c compiled: dlopen and the FMI 2 / FMI 3 C APIs, no FMI library."""
    import shutil

    cc = shutil.which("cc") or shutil.which("gcc")
    exe = tmp_path_factory.mktemp("importer") / "fmu_run"
    subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror",
                    f"-I{REPO / 'fmu_src' / 'fmi' / 'include'}", "-o", str(exe),
                    str(REPO / "fmu_src" / "fmi" / "tools" / "fmu_run.c"), "-ldl"], check=True, capture_output=True)
    return exe


def _extracted(path, tmp_path, version):
    target = tmp_path / f"fmi{version}"
    with zipfile.ZipFile(path) as zf:
        zf.extractall(target)
    return target


C_TAU = [0.5, 1.0, -0.5, 1.0, 0.5, -1.0, -0.5, 1.0]


@pytest.mark.parametrize("version", [2, 3])
def test_own_c_importer_runs_the_closed_loop_fmu_bit_for_bit(fmus, c_importer, tmp_path, version):
    """PCWSystem (no inputs) in our own dlopen importer: fmpy's pose exactly, and the state replay identical."""
    system = fmus[version].parent / "PCWSystem.fmu"
    folder = _extracted(system, tmp_path, version)
    proc = subprocess.run([str(c_importer), str(folder), str(version), "250", "0.004"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert lines["replay"] == "identical"
    slave = Slave(system)
    slave.initialize()
    for _ in range(250):
        slave.step(0.004)
    expected = slave.get("pose")
    slave.free()
    assert abs(expected[1]) > 1e-2
    assert [float(x) for x in lines["pose"].split()] == expected.tolist()


@pytest.mark.parametrize("version", [2, 3])
def test_own_c_importer_agrees_with_fmpy_bit_for_bit(fmus, c_importer, tmp_path, version):
    folder = _extracted(fmus[version], tmp_path, version)
    proc = subprocess.run([str(c_importer), str(folder), str(version), "250", "0.004", *map(str, C_TAU)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert lines["replay"] == "identical"  # save, serialize, deserialize, restore, replay inside the importer
    slave = Slave(fmus[version])
    slave.initialize()
    slave.set("tau", C_TAU)
    for _ in range(250):
        slave.step(0.004)
    expected = slave.get("pose")
    slave.free()
    assert np.abs(expected).max() > 1e-3
    assert [float(x) for x in lines["pose"].split()] == expected.tolist()


@pytest.mark.parametrize("case", ["PCWBase", "PCWSystem", "PCWBase+PCWController"])
@pytest.mark.parametrize("version", [2, 3])
def test_valgrind_finds_no_leak_or_error(fmus, c_importer, tmp_path, version, case):
    """Our importer under valgrind: PCWBase with torques, PCWSystem, and PCWBase + PCWController wired in a
    loop (save, serialize, restore and replay in the first two)."""
    import shutil

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.fail("valgrind is not installed (Debian/Ubuntu: apt-get install valgrind)")
    folders = {n: _extracted(fmus[version].parent / f"{n}.fmu", tmp_path / n, version)
               for n in ("PCWBase", "PCWController", "PCWSystem")}
    args = {"PCWBase": [str(folders["PCWBase"]), str(version), "20", "0.004", *map(str, C_TAU)],
            "PCWSystem": [str(folders["PCWSystem"]), str(version), "20", "0.004"],
            "PCWBase+PCWController": ["--loop", str(folders["PCWBase"]), str(folders["PCWController"]), str(version),
                                      "20", "0.004"]}[case]
    proc = subprocess.run([valgrind, "--leak-check=full", "--errors-for-leak-kinds=all", "--error-exitcode=9",
                           "-q", str(c_importer), *args], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "pose" in proc.stdout


# --- Java importers from Maven Central -------------------------------------------------------------------------
JAVA_DIR = REPO / "fmu_src" / "fmi" / "tools" / "java"


@pytest.fixture(scope="session")
def java_classpath(session_once):
    """FMI4j and JavaFMI fetched by Maven (cached in ~/.m2 after the first run), resolved once per test session."""
    import shutil

    missing = [tool for tool in ("java", "mvn") if shutil.which(tool) is None]
    if missing:
        pytest.fail(f"{' and '.join(missing)} not installed (Debian/Ubuntu: apt-get install default-jdk maven)")

    def make(folder):
        proc = subprocess.run(["mvn", "-q", "-f", str(JAVA_DIR / "pom.xml"), "dependency:build-classpath",
                               f"-Dmdep.outputFile={folder / 'classpath.txt'}"], capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]

    return (session_once("java-classpath", make) / "classpath.txt").read_text().strip()


@pytest.fixture(scope="session")
def fmpy_pose(fmus):
    slave = Slave(fmus[2])
    slave.initialize()
    slave.set("tau", C_TAU)
    for _ in range(250):
        slave.step(0.004)
    pose = slave.get("pose").tolist()
    slave.free()
    return pose


@pytest.mark.parametrize("importer", ["fmi4j", "javafmi"])
def test_java_importers_run_the_fmi2_fmu_bit_for_bit(fmus, java_classpath, fmpy_pose, importer):
    """FMI4j (JNI) and JavaFMI (JNA; it writes every start value in init) give fmpy's pose exactly; FMI4j
    also saves, serializes, restores and replays the FMU state."""
    proc = subprocess.run(["java", "--add-opens", "java.prefs/java.util.prefs=ALL-UNNAMED", "-cp", java_classpath,
                           str(JAVA_DIR / "RunFmu.java"), importer, str(fmus[2]), "250", "0.004", *map(str, C_TAU)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert [float(x) for x in lines["pose"].split()] == fmpy_pose
    if importer == "fmi4j":
        assert lines["replay"] == "identical"


def _fmpy_loop(fmus, version=2, steps=250, h=0.004):
    """PCWBase + PCWController from their defaults in Jacobi order in fmpy: PCWBase's final pose."""
    base, ctrl = Slave(fmus[version].parent / "PCWBase.fmu"), Slave(fmus[version].parent / "PCWController.fmu")
    base.initialize()
    ctrl.initialize()
    q, dv, tau = base.get("q"), base.get("drive_velocity"), ctrl.get("tau")
    for _ in range(steps):
        ctrl.set("joint_position_measured", q)
        ctrl.set("drive_velocity", dv)
        base.set("tau", tau)
        base.step(h)
        ctrl.step(h)
        q, dv, tau = base.get("q"), base.get("drive_velocity"), ctrl.get("tau")
    pose = base.get("pose").tolist()
    base.free()
    ctrl.free()
    return pose


def test_fmi4j_runs_the_controller_wired_to_the_base_bit_for_bit(fmus, java_classpath):
    """PCWController with its inputs wired to PCWBase's outputs in FMI4j: fmpy's loop exactly."""
    expected = _fmpy_loop(fmus)
    assert np.abs(expected).max() > 1e-4
    proc = subprocess.run(["java", "-cp", java_classpath, str(JAVA_DIR / "RunFmu.java"), "fmi4j-loop",
                           str(fmus[2].parent / "PCWBase.fmu"), str(fmus[2].parent / "PCWController.fmu"), "250",
                           "0.004"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert [float(x) for x in lines["pose"].split()] == expected


@pytest.mark.parametrize("version", [2, 3])
def test_own_c_importer_runs_the_controller_wired_to_the_base_bit_for_bit(fmus, c_importer, tmp_path, version):
    expected = _fmpy_loop(fmus, version)
    folders = [_extracted(fmus[version].parent / f"{n}.fmu", tmp_path / n, version) for n in ("PCWBase", "PCWController")]
    proc = subprocess.run([str(c_importer), "--loop", *map(str, folders), str(version), "250", "0.004"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert [float(x) for x in lines["pose"].split()] == expected


@pytest.mark.parametrize("importer", ["fmi4j", "javafmi"])
def test_java_importers_run_the_closed_loop_fmu_bit_for_bit(fmus, java_classpath, importer):
    """PCWSystem (FMI 2, no inputs: D2 on the paper shuttle by default) gives fmpy's pose exactly in both Java
    importers, after 1 s of the shuttle; FMI4j also replays it from a serialized state."""
    system = fmus[2].parent / "PCWSystem.fmu"
    slave = Slave(system)
    slave.initialize()
    for _ in range(250):
        slave.step(0.004)
    expected = slave.get("pose").tolist()
    slave.free()
    assert abs(expected[1]) > 1e-2  # it moved along the shuttle
    proc = subprocess.run(["java", "--add-opens", "java.prefs/java.util.prefs=ALL-UNNAMED", "-cp", java_classpath,
                           str(JAVA_DIR / "RunFmu.java"), importer, str(system), "250", "0.004"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in proc.stdout.strip().splitlines())
    assert [float(x) for x in lines["pose"].split()] == expected
    if importer == "fmi4j":
        assert lines["replay"] == "identical"


# --- fuzzing ---------------------------------------------------------------------------------------------------
FUZZ_RUNS = 25000  # executions per CI run (a few seconds under the sanitizers)


FUZZ_FLAGS = ("-std=c99", "-g", "-O1", "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all")


def _fuzz_includes(gen) -> list[str]:
    src = REPO / "fmu_src"
    return [f"-I{src / 'include'}", f"-I{src / 'core'}", f"-I{src / 'fmi'}", "-isystem", str(src / "fmi" / "include"),
            f"-I{gen}"]


def _clang() -> str:
    import shutil

    clang = shutil.which("clang") or shutil.which("clang-14")
    if clang is None:
        pytest.fail("clang with libFuzzer is not installed "
                    "(Debian/Ubuntu: apt-get install clang-14 libclang-rt-14-dev)")
    return clang


@pytest.fixture(scope="session")
def fuzz_objects(session_once):
    """The objects every fuzzer links (the C core and the FMI layers, under the sanitizers), compiled once per
    session: nine tenths of a fuzzer's build. Only fuzz_fmi.c and the model's file differ per model."""
    from concurrent.futures import ThreadPoolExecutor

    from pcwmodel.fmu.generate import write_generated

    clang = _clang()
    src = REPO / "fmu_src"
    units = ([src / "fmi" / f for f in ("fmi2.c", "fmi3.c", "fmu_layer.c")] + sorted((src / "core").glob("*.c"))
             + sorted((src / "core" / "musl").glob("musl_*.c")))

    def make(folder):
        write_generated(folder / "gen")

        def compile_unit(unit):
            return subprocess.run([clang, *FUZZ_FLAGS, *_fuzz_includes(folder / "gen"), "-c", str(unit), "-o",
                                   str(folder / f"{unit.parent.name}_{unit.stem}.o")], capture_output=True, text=True)

        with ThreadPoolExecutor(max_workers=2) as pool:
            for unit, proc in zip(units, pool.map(compile_unit, units)):
                assert proc.returncode == 0, f"{unit.name}: {proc.stderr[-3000:]}"

    return session_once("fuzz-objects", make)


@pytest.mark.parametrize("model", ["PCWBase", "PCWController", "PCWSystem"])
def test_fuzzer_over_the_fmi_api_finds_no_crash(fuzz_objects, tmp_path, model):
    """libFuzzer (clang) with AddressSanitizer and UBSan over random call sequences of both FMI APIs:
    parameters, inputs, step sizes, times, state blobs (fmu_src/fmi/tools/fuzz_fmi.c)."""
    src = REPO / "fmu_src"
    exe = tmp_path / f"fuzz_{model}"
    build = subprocess.run([_clang(), *FUZZ_FLAGS, *_fuzz_includes(fuzz_objects / "gen"), f"-DFUZZ_MODEL={model}",
                            str(src / "fmi" / "tools" / "fuzz_fmi.c"), str(src / "fmi" / f"{model.lower()}.c"),
                            *sorted(str(p) for p in fuzz_objects.glob("*.o")), "-lm", "-o", str(exe)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-3000:]
    (tmp_path / "corpus").mkdir()
    runs = FUZZ_RUNS if model == "PCWBase" else FUZZ_RUNS // 3  # a closed-loop step costs more
    proc = subprocess.run([str(exe), f"-runs={runs}", "-seed=20050418", "-max_len=512", "-print_final_stats=1",
                           str(tmp_path / "corpus")], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert f"stat::number_of_executed_units: {runs}" in proc.stderr


# --- SSP ---------------------------------------------------------------------------------------------------------
def test_ssp_runs_in_fmpy_with_one_step_of_delay_per_connection(fmus, tmp_path):
    """PCWBase in an SSP 1.0 package, torques from system inputs: fmpy.ssp applies a connection after the
    step, so the FMU sees the input one communication step late (its connectors start at 0)."""
    from fmpy.ssp.simulation import simulate_ssp

    from pcwmodel.fmu.ssp import write_ssp

    ssp = write_ssp(tmp_path / "base.ssp", "BaseAlone", {"base": fmus[2]}, inputs=[("tau", "base.tau")],
                    outputs=[("pose", "base.pose")])
    result = simulate_ssp(str(ssp), stop_time=0.2, step_size=0.004,
                          input={f"tau[{k + 1}]": (lambda t, v=v: v) for k, v in enumerate(C_TAU)})
    slave = Slave(fmus[2])
    slave.initialize()
    expected = []
    for k in range(len(result)):
        slave.set("tau", C_TAU if k > 0 else [0.0] * 8)  # the first step runs on the connectors' zeros
        slave.step(0.004)
        expected.append(slave.get("pose"))
    slave.free()
    got = np.column_stack([result[f"pose[{k}]"] for k in (1, 2, 3)])
    assert len(result) >= 50 and np.abs(got[-1]).max() > 1e-4
    np.testing.assert_array_equal(got, np.array(expected))


def test_fmi3_arrays_move_through_one_reference_each(fmus, torques):
    from fmpy.fmi1 import FMICallException

    slave = _started(fmus[3])
    slave.set("tau", torques[3])
    slave.step(0.01)
    vr = {v.name: v.valueReference for v in slave.md.modelVariables}
    both = slave.fmu.getFloat64([vr["q"], vr["qd"]], nValues=16)
    np.testing.assert_array_equal(both, np.concatenate([slave.get("q"), slave.get("qd")]))
    assert slave.fmu.getString([vr["contact.normal_load_model"]]) == ["statics"]
    assert slave.get("newton_converged").tolist() == [True]
    with pytest.raises(FMICallException):
        slave.fmu.getFloat64([vr["q"], vr["qd"]], nValues=15)
    assert "the references need 16 values, nValues = 15" in slave.log_text()
    slave.free()


def test_fmi2_elements_have_consecutive_references(fmus, torques):
    slave = _started(fmus[2])
    slave.set("tau", torques[3])
    slave.step(0.01)
    vr = {v.name: v.valueReference for v in slave.md.modelVariables}
    q = slave.get("q")
    assert slave.fmu.getReal([vr["q[8]"], vr["q[1]"]]) == [q[7], q[0]]
    assert [vr[f"q[{k}]"] for k in range(1, 9)] == list(range(vr["q[1]"], vr["q[1]"] + 8))
    assert slave.fmu.getString([vr["contact.normal_load_model"]]) == [b"statics"]
    slave.free()


# --- every parameter reaches the plant ----------------------------------------------------------------------
def _other_robot(load_model: str) -> Robot:
    """The default robot with every field changed (so a parameter the FMU dropped would show)."""
    return Robot.default().replace(
        h=np.array([0.31, 0.29, 0.30, 0.32]), beta=np.deg2rad([44.0, 137.0, 226.0, 313.0]),
        b=np.array([0.041, 0.038, 0.043, 0.040]), r=np.array([0.074, 0.076, 0.075, 0.077]),
        chassis_mass=80.0, chassis_inertia=5.5, chassis_cg=np.array([0.03, 0.015]), cg_height=0.3,
        link_mass=2.5, link_inertia=0.011, link_cg_from_contact=0.012, wheel_inertia=0.016,
        steer_rotor_inertia=0.005, mu=0.6, slip_stiffness=50.0, creep_speed=0.5, rolling_resistance=0.015, normal_load_model=load_model,
        steer_viscous=0.06, steer_coulomb=0.25, drive_viscous=0.03, drive_coulomb=0.12, coulomb_smoothing=0.012,
        torque_limit=9.0, encoder_counts_per_motor_rev=1024, steer_gear_ratio=50.0, drive_gear_ratio=30.0,
        velocity_estimator="drive", drive_velocity_rate_hz=2000.0, drive_velocity_filter_hz=80.0,
        observer_bandwidth_hz=25.0, gravity=9.8, floor_twist_load=5.0)


@pytest.mark.parametrize("load_model", ["statics", "uniform"])
def test_every_robot_field_reaches_the_plant(fmus, torques, load_model):
    """A robot with every field changed, given as FMU parameters, follows pcwmodel.plant of that robot."""
    from pcwmodel.fmu.variables import PCWBASE_DEAD_FIELDS, robot_parameters

    robot = _other_robot(load_model)
    params = {v.name: list(v.start) if v.is_array else v.start[0]
              for v in robot_parameters(robot, exclude=PCWBASE_DEAD_FIELDS)}
    for default in robot_parameters(Robot.default(), exclude=PCWBASE_DEAD_FIELDS):  # every parameter really differs from its default
        if default.type != "String":
            assert list(default.start) != list(np.atleast_1d(params[default.name])), default.name
    plant = Plant(robot, H)
    state = plant.initial_state(pose=POSE0, phi=PHI0)
    slave = Slave(fmus[3])
    slave.initialize({**params, "initial_pose": POSE0, "initial_steer": PHI0})
    for k in range(220):  # through the periods beyond the torque limit
        for _ in range(4):
            state, info = plant.step(state, torques[k])
        slave.set("tau", torques[k])
        saturated = np.abs(torques[k]) > robot.torque_limit
        assert slave.step(PERIOD) == int(saturated.any())  # a warning exactly when a torque saturated
        assert slave.get("saturated_joints")[0] == saturated.sum()
    q = np.empty(8)
    q[0::2], q[1::2] = state.q[3:7], state.q[7:]
    np.testing.assert_allclose(slave.get("pose"), state.q[:3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(slave.get("q"), q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(slave.get("normal_load"), info.normal_load, rtol=1e-9)
    np.testing.assert_array_equal(slave.get("encoder"), plant.encoder_counts(state))
    assert np.abs(torques[:220]).max() > robot.torque_limit  # the lower limit saturated some torques
    slave.free()


def test_symbol_listing_skips_only_the_fmi3_files_that_compile_like_their_fmi2_twins(tmp_path):
    """A file is listed once for both versions only if it is the same in both trees and includes, directly or
    through a header, no file that differs between them."""
    files = {"same.c": (b'#include "ok.h"\n', b'#include "ok.h"\n'), "ok.h": (b"int a;\n", b"int a;\n"),
             "via.c": (b'#include "wrap.h"\n', b'#include "wrap.h"\n'), "wrap.h": (b'#include "v.h"\n',) * 2,
             "v.h": (b"#define V 2\n", b"#define V 3\n"), "fmi2.c": (b"int f2;\n", None), "fmi3.c": (None, b"int f3;\n")}
    for name, texts in files.items():
        for version, text in zip((2, 3), texts):
            if text is not None:
                (tmp_path / f"fmi{version}").mkdir(exist_ok=True)
                (tmp_path / f"fmi{version}" / name).write_bytes(text)
    assert fmu_build._same_in_both_versions(tmp_path) == {"same.c", "ok.h"}
