"""Portable FMUs: the Linux binaries against glibc 2.17, the Windows binaries run by our own importer under
Wine, the macOS binaries' format, and source FMUs that build anywhere (two linked into one program, fmpy's
build, plain cc with hidden internals).

The shipped binaries are cross-compiled with zig (the ``ziglang`` package); the test importer for Windows is
cross-compiled with another toolchain, Debian's MinGW-w64 GCC, and runs under Debian's Wine.
"""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

import shared_builds
from pcwmodel.fmu import build as fmu_build
from pcwmodel.fmu.slave import Slave

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "fmu_src" / "fmi" / "tools"
INCLUDE = REPO / "fmu_src" / "fmi" / "include"
MODELS = ("PCWBase", "PCWController", "PCWSystem")
C_TAU = [0.5, 1.0, -0.5, 1.0, 0.5, -1.0, -0.5, 1.0]


@pytest.fixture(scope="module")
def built(default_fmus):
    if fmu_build.zig_command() is None:
        pytest.fail("the zig cross compiler is not installed (pip install ziglang)")
    assert fmu_build.available_platforms() == list(fmu_build.PLATFORMS)  # with zig the default is every platform
    out, _ = default_fmus  # built once per session (conftest.shared_fmus)
    return out


def _extract(fmu: Path, target: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(target)
    return target


# --- Linux: the glibc floor and the exported symbols ---------------------------------------------------------
def _readelf(*args) -> str:
    exe = shutil.which("readelf")
    if exe is None:
        pytest.fail("readelf is not installed (Debian/Ubuntu: apt-get install binutils)")
    return subprocess.run([exe, *args], capture_output=True, text=True, check=True).stdout


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", MODELS)
def test_linux_binaries_need_no_symbol_newer_than_glibc_2_17(built, tmp_path, name, version):
    folder = {2: "linux64", 3: "x86_64-linux"}[version]
    lib = _extract(built / f"fmi{version}" / f"{name}.fmu", tmp_path) / "binaries" / folder / f"{name}.so"
    needed = {tuple(int(x) for x in v.split(".")) for v in re.findall(r"GLIBC_([0-9.]+)", _readelf("-V", "-W", str(lib)))}
    assert needed and max(needed) <= fmu_build.GLIBC_FLOOR, sorted(needed)
    # the dynamic symbol table: only the FMI API is defined and visible
    exported = [line.split()[-1] for line in _readelf("--dyn-syms", "-W", str(lib)).splitlines()
                if re.match(r"\s*\d+:", line) and " GLOBAL " in line and " UND " not in line]
    assert exported and all(re.fullmatch(rf"fmi{version}[A-Z]\w*", s) for s in exported), exported
    needed_libs = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", _readelf("-d", "-W", str(lib)))
    assert set(needed_libs) <= {"libc.so.6", "libm.so.6"}, needed_libs


# --- Windows: our own importer under Wine ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def importers(session_once):
    """fmu_run for Linux (cc) and for Windows (Debian's MinGW-w64 GCC: a toolchain and C runtime other than the
    FMUs' own), compiled once per test session."""
    mingw = shutil.which("x86_64-w64-mingw32-gcc")
    if mingw is None:
        pytest.fail("the MinGW-w64 cross compiler is not installed (Debian/Ubuntu: apt-get install "
                    "gcc-mingw-w64-x86-64-win32)")

    def make(out):
        cc = shutil.which("cc") or shutil.which("gcc")
        src = str(TOOLS / "fmu_run.c")
        subprocess.run([cc, "-std=c99", "-O2", f"-I{INCLUDE}", "-o", str(out / "fmu_run"), src, "-ldl"], check=True,
                       capture_output=True)
        subprocess.run([mingw, "-std=c99", "-O2", f"-I{INCLUDE}", "-o", str(out / "fmu_run.exe"), src], check=True,
                       capture_output=True)

    return session_once("fmu-importers", make)


@pytest.fixture(scope="module")
def wine(session_once) -> tuple[str, dict]:
    """(wine, its environment): the prefix is created or brought up to date once per test session
    (tests/shared_builds.py) before any test runs in it, so the Wine tests may run side by side."""
    exe, env, make = shared_builds.wine()
    if exe is None:
        pytest.fail("Wine is not installed (Debian/Ubuntu: apt-get install wine wine64)")
    session_once("wine-prefix", make)
    return exe, env


def _bits(stdout: str) -> list[str]:
    return dict(line.split(" ", 1) for line in stdout.strip().splitlines())["bits"].split()


def _poses(bits) -> np.ndarray:
    return np.array([struct.unpack(">d", bytes.fromhex(b))[0] for b in bits])


def _outputs(stdout: str) -> str:
    return dict(line.split(" ", 1) for line in stdout.strip().splitlines())["outputs"]


@pytest.mark.parametrize("version", [2, 3])
def test_windows_binaries_run_in_our_importer_under_wine_bit_for_bit_like_linux(built, importers, wine, tmp_path,
                                                                               version):
    """PCWBase alone (held torques, 1 s), PCWBase + PCWController wired by the importer (1 s) and PCWSystem
    (10 s of the shuttle) on the win64 / x86_64-windows DLLs under Wine and on the Linux .so: every Real output
    after every communication step is the same bit pattern (the importer hashes them all, FNV-1a over the IEEE-754
    bits), and so is the final pose. Both builds compute sin, cos, exp, ... with the same musl code
    (fmu_src/core/pcw_libm.h), not their C runtime's, and the same unfused arithmetic (-ffp-contract=off)."""
    wine, env = wine
    dirs = {n: _extract(built / f"fmi{version}" / f"{n}.fmu", tmp_path / n) for n in MODELS}
    cases = {"base": [str(dirs["PCWBase"]), str(version), "250", "0.004", *map(str, C_TAU)],
             "loop": ["--loop", str(dirs["PCWBase"]), str(dirs["PCWController"]), str(version), "250", "0.004"],
             "system": [str(dirs["PCWSystem"]), str(version), "2500", "0.004"]}
    for case, args in cases.items():
        linux = subprocess.run([str(importers / "fmu_run"), *args], capture_output=True, text=True, timeout=60)
        assert linux.returncode == 0, linux.stderr
        windows = subprocess.run([wine, str(importers / "fmu_run.exe"), *args], capture_output=True, text=True,
                                 timeout=300, env=env)
        assert windows.returncode == 0, windows.stderr[-2000:]
        a, b = _poses(_bits(linux.stdout)), _poses(_bits(windows.stdout))
        assert np.abs(a).max() > 1e-4, case  # the base moved
        assert _bits(windows.stdout) == _bits(linux.stdout), (case, a - b)
        count, _, digest = _outputs(linux.stdout).partition(" hash ")
        assert int(count) >= {"base": 50, "loop": 60, "system": 30}[case], case  # every Real output is hashed
        assert _outputs(windows.stdout) == _outputs(linux.stdout), case
        if case != "loop":
            assert "replay identical" in windows.stdout  # FMU state saved, serialized and restored on Windows


def test_the_fmus_call_no_transcendental_function_of_the_c_library(built, tmp_path):
    """The Linux binaries import sqrt, floor, fmod, nearbyint (exact everywhere) but no sin, cos, exp, atan2,
    pow, hypot, log1p or tanh: those are compiled in (musl), so no platform's C runtime rounds them its way."""
    rounding = {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "exp", "exp2", "expm1",
                "log", "log2", "log10", "log1p", "pow", "hypot", "cbrt", "erf", "erfc", "lgamma", "tgamma"}
    for name in MODELS:
        for version, folder in ((2, "linux64"), (3, "x86_64-linux")):
            lib = _extract(built / f"fmi{version}" / f"{name}.fmu", tmp_path / f"{name}{version}") / "binaries" \
                / folder / f"{name}.so"
            imported = {m.group(1) for m in re.finditer(r" UND ([A-Za-z_]\w*)", _readelf("--dyn-syms", "-W", str(lib)))}
            assert imported & {"sqrt", "memcpy"} and not imported & rounding, (name, version, sorted(imported))
            assert (lib.parents[2] / "documentation" / "licenses" / "musl.txt").is_file()  # musl's MIT licence


def _pe_imports(dll: Path) -> tuple[int, dict[str, set[str]]]:
    """(entry point address, {imported DLL: its imported functions}) of a PE file, read with binutils' objdump."""
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.fail("objdump is not installed (Debian/Ubuntu: apt-get install binutils)")
    text = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    entry = int(re.search(r"^AddressOfEntryPoint\s+([0-9a-fA-F]+)", text, re.M).group(1), 16)
    imports: dict[str, set[str]] = {}
    current = None
    for line in text.split("The Import Tables", 1)[1].split("The Export Tables", 1)[0].splitlines():
        if m := re.match(r"\s*DLL Name: (\S+)", line):
            current = imports.setdefault(m.group(1).lower(), set())
        elif current is not None and (m := re.match(r"\s+[0-9a-f]+\s+[0-9a-f]+\s+([A-Za-z_]\w*)\s*$", line)):
            current.add(m.group(1))
    return entry, imports


@pytest.mark.parametrize("name", MODELS)
def test_windows_binaries_import_the_ucrt_alone_and_no_transcendental_function(built, tmp_path, name):
    """The DLLs link ucrtbase.dll and nothing else: no C runtime startup (no entry point), no MinGW-w64 support
    library, no API-set forwarders; of its functions only exact ones (no sin, exp, pow: musl's are compiled in)."""
    allowed = {"malloc", "calloc", "free", "strchr", "strcmp", "strcpy", "strncmp", "strtod", "strlen", "memcpy",
               "memset", "memmove", "nearbyint", "__stdio_common_vsprintf"}
    for version, folder in ((2, "win64"), (3, "x86_64-windows")):
        dll = _extract(built / f"fmi{version}" / f"{name}.fmu", tmp_path / str(version)) / "binaries" / folder \
            / f"{name}.dll"
        entry, imports = _pe_imports(dll)
        assert entry == 0, hex(entry)
        assert list(imports) == ["ucrtbase.dll"], imports
        assert {"malloc", "free", "__stdio_common_vsprintf"} <= imports["ucrtbase.dll"] <= allowed, imports


# --- macOS: built and checked for format, not run --------------------------------------------------------------
@pytest.mark.parametrize("name", MODELS)
def test_darwin_binaries_are_mach_o_dylibs_of_their_architecture(built, tmp_path, name):
    """Not run here (no macOS): the binaries are 64-bit Mach-O dynamic libraries of the right CPU."""
    cpu = {"x86_64-darwin": 0x01000007, "aarch64-darwin": 0x0100000C, "darwin64": 0x01000007}
    for version, folders in ((2, ("darwin64",)), (3, ("x86_64-darwin", "aarch64-darwin"))):
        root = _extract(built / f"fmi{version}" / f"{name}.fmu", tmp_path / str(version))
        for folder in folders:
            data = (root / "binaries" / folder / f"{name}.dylib").read_bytes()
            magic, cputype, _, filetype = struct.unpack("<IiiI", data[:16])
            assert magic == 0xFEEDFACF and cputype == cpu[folder] and filetype == 6  # MH_DYLIB
            assert f"@rpath/{name}.dylib\0".encode() in data  # its install name, not the folder it was built in


@pytest.mark.parametrize("name", MODELS)
def test_no_binary_records_the_folder_it_was_built_in(built, tmp_path, name):
    """No debug information, no PDB record, no absolute install name: nothing in a binary depends on where it
    was built, so the same sources give the same bytes on every machine (checked by hand with two stage caches;
    tests/test_fmu_describe.py compares two builds in one)."""
    stage = str(fmu_build.stage_root()).encode()
    for version in (2, 3):
        root = _extract(built / f"fmi{version}" / f"{name}.fmu", tmp_path / str(version))
        binaries = [p for p in (root / "binaries").rglob("*") if p.is_file()]
        assert len(binaries) == {2: 3, 3: 4}[version]
        for lib in binaries:
            data = lib.read_bytes()
            assert stage not in data and b"pcw-omnibase" not in data and b".pdb" not in data, lib


# --- source FMUs ---------------------------------------------------------------------------------------------
def _vr(xml: str, name: str) -> int:
    return int(re.search(rf'name="{re.escape(name)}" valueReference="(\d+)"', xml).group(1))


def test_two_source_fmus_link_into_one_program(built, importers, tmp_path):
    """PCWBase and PCWController compiled from sources/ with FMI2_FUNCTION_PREFIX=<Model>_ link into one
    executable (no duplicate symbol: every internal one carries the model's prefix) that runs the loop
    bit for bit like the two shipped shared libraries in our importer."""
    cc = shutil.which("cc") or shutil.which("gcc")
    objects, xml = [], {}
    for name in ("PCWBase", "PCWController"):
        root = _extract(built / "fmi2" / f"{name}.fmu", tmp_path / name)
        xml[name] = (root / "modelDescription.xml").read_text()
        listed = re.findall(r'<File name="([^"]+)"', xml[name])
        assert listed and all(f.startswith(f"{name}_") for f in listed)
        for f in listed:
            obj = tmp_path / f"{f}.o"
            subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", f"-DFMI2_FUNCTION_PREFIX={name}_", "-c",
                            "-o", str(obj), str(root / "sources" / f)], check=True, capture_output=True)
            objects.append(obj)
    nm = subprocess.run(["nm", "-g", "--defined-only", "-P", *map(str, objects)], capture_output=True, text=True,
                        check=True).stdout
    defined = [line.split()[0] for line in nm.splitlines() if line and not line.endswith(":")]
    assert defined and all(s.startswith(("PCWBase_", "PCWController_")) for s in defined)
    exe = tmp_path / "two_fmus"
    proc = subprocess.run([cc, "-std=c99", f"-I{INCLUDE}", "-o", str(exe), str(TOOLS / "two_fmus.c"),
                           *map(str, objects), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    b, c = xml["PCWBase"], xml["PCWController"]
    guid = {n: re.search(r'guid="([^"]+)"', xml[n]).group(1) for n in xml}
    run = subprocess.run([str(exe), guid["PCWBase"], guid["PCWController"], "250", "0.004",
                          *map(str, [_vr(b, "q[1]"), _vr(b, "drive_velocity[1]"), _vr(b, "tau[1]"), _vr(b, "pose[1]"),
                                     _vr(c, "joint_position_measured[1]"), _vr(c, "drive_velocity[1]"),
                                     _vr(c, "tau[1]")])], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    shared = subprocess.run([str(importers / "fmu_run"), "--loop", str(tmp_path / "PCWBase"),
                             str(tmp_path / "PCWController"), "2", "250", "0.004"], capture_output=True, text=True)
    assert shared.returncode == 0, shared.stderr
    assert _bits(run.stdout) == _bits(shared.stdout)
    assert np.abs(_poses(_bits(run.stdout))).max() > 1e-4


def test_fmpy_builds_the_source_fmu_and_it_runs_like_the_shipped_binary(built, tmp_path):
    """fmpy.build.build_platform_binary follows sources/buildDescription.xml (CMake, the system compiler)."""
    from fmpy.build import build_platform_binary

    root = _extract(built / "fmi3" / "PCWSystem.fmu", tmp_path / "fmu")
    (root / "binaries" / "x86_64-linux" / "PCWSystem.so").unlink()
    (tmp_path / "build").mkdir()
    build_platform_binary(root, build_dir=tmp_path / "build")
    assert (root / "binaries" / "x86_64-linux" / "PCWSystem.so").is_file()
    rows = []
    for unzip in (None, str(root)):
        s = Slave(built / "fmi3" / "PCWSystem.fmu", unzip_dir=unzip)
        s.initialize({"controller": 3}, 0.0, None)
        for _ in range(100):
            s.step(0.004)
        rows.append(np.concatenate([s.get("pose"), s.get("tau")]))
        s.free()
    np.testing.assert_array_equal(rows[1], rows[0])


@pytest.mark.parametrize("version", [2, 3])
def test_the_documented_cc_command_hides_every_internal_symbol(built, tmp_path, version):
    """sources/README.md's Linux command, run as written (cc instead of zig): only the FMI API is exported."""
    root = _extract(built / f"fmi{version}" / "PCWController.fmu", tmp_path)
    readme = (root / "sources" / "README.md").read_text()
    command = re.search(r"# Linux.*\n\s+(cc .*\\\n\s+.*-lm)", readme).group(1).replace("\\\n", " ")
    (root / "binaries" / {2: "linux64", 3: "x86_64-linux"}[version] / "PCWController.so").unlink()
    subprocess.run(command, shell=True, check=True, cwd=root, capture_output=True)
    lib = root / "binaries" / {2: "linux64", 3: "x86_64-linux"}[version] / "PCWController.so"
    exported = [line.split()[-1] for line in _readelf("--dyn-syms", "-W", str(lib)).splitlines()
                if re.match(r"\s*\d+:", line) and " GLOBAL " in line and " UND " not in line]
    assert exported and all(s.startswith(f"fmi{version}") for s in exported)
    s = Slave(built / f"fmi{version}" / "PCWController.fmu", unzip_dir=str(root))
    s.initialize()
    s.step(0.04)
    assert np.abs(s.get("tau")).max() > 0.0
    s.free()


def test_platforms_option_names_a_bad_platform():
    with pytest.raises(fmu_build.BuildError) as info:
        fmu_build.parse_platforms("x86_64-linux,sparc-solaris")
    assert "unknown platform 'sparc-solaris'" in str(info.value) and "\n" not in str(info.value)
    assert info.value.exit_code == 2  # bad input, not a failed build
    assert fmu_build.parse_platforms("all") == list(fmu_build.PLATFORMS)
    assert fmu_build.parse_platforms(None) == fmu_build.available_platforms()
