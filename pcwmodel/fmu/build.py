"""``pcw fmu build --out DIR [--platforms ...]``: generate, compile and zip every FMU.

Writes ``DIR/fmi2/<Model>.fmu`` and ``DIR/fmi3/<Model>.fmu`` for PCWBase, PCWController and PCWSystem, and
``DIR/PCWSystem.ssp`` (SSP 1.0: PCWBase and PCWController wired in FMI 2). Each FMU carries its C sources in
``sources/`` (a source FMU: FMI 2 lists the files in modelDescription.xml, FMI 3 in sources/buildDescription.xml)
and binaries for the chosen platforms:

================  =====================  ===========================  =============================================
platform          FMI 2 folder           FMI 3 folder                 built with
================  =====================  ===========================  =============================================
x86_64-linux      linux64                x86_64-linux                 zig cc, glibc 2.17 baseline (manylinux2014)
x86_64-windows    win64                  x86_64-windows               zig cc, MinGW-w64 headers, the UCRT alone
x86_64-darwin     darwin64               x86_64-darwin                zig cc, macOS SDK stubs shipped with zig
aarch64-darwin    (none in FMI 2)        aarch64-darwin               zig cc
native            this machine's         this machine's               CMake and the system C compiler
================  =====================  ===========================  =============================================

The cross compiler is the ``ziglang`` package from PyPI (clang, lld and the C libraries of every target in one
wheel, no SDK to install): one toolchain builds all four from this Linux machine, links the Linux binary against
glibc 2.17's symbol versions (so it loads on RHEL 7/8/9 and Ubuntu 18.04+), and is installed by pip like every
other dependency. Without zig only ``native`` can be built; the default builds every platform the machine can.

The Windows DLLs link the Universal C Runtime (ucrtbase.dll) and nothing else: no C runtime startup code, no
MinGW-w64 support library (``WINDOWS_UCRT_ONLY``). That keeps the host process free of a second runtime, and
spares each machine's first build zig's compilation of the MinGW-w64 runtime (about 85 CPU-seconds).

Every binary is compiled from the very files shipped in ``sources/``, with the command that
``sources/README.md`` documents: the same sources, flags and symbol hiding a user gets.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from ..errors import PcwError
from .generate import source_files, units, with_sources, wrapper_name, wrapper_text, write_generated
from .describe import generation_date
from .documentation import index_html
from .variables import MODELS

FMU_SRC = Path(__file__).resolve().parents[2] / "fmu_src"
_FIXED_DATE = (2026, 1, 1, 0, 0, 0)  # zip timestamps: the same sources give the same archive

# Compiler flags of every binary: C99, optimised, IEEE arithmetic without contraction (no fused multiply-add
# on targets that have it, so every platform computes the same products and sums), hidden symbols, and no debug
# information (zig cc emits DWARF by default: it tripled the size of a binary and recorded the build folder).
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fvisibility=hidden", "-DNDEBUG", "-g0")

PLATFORMS = {
    # name: (zig target, FMI 2 folder, FMI 3 folder, library suffix)
    "x86_64-linux": ("x86_64-linux-gnu.2.17", "linux64", "x86_64-linux", ".so"),
    "x86_64-windows": ("x86_64-windows-gnu", "win64", "x86_64-windows", ".dll"),
    "x86_64-darwin": ("x86_64-macos", "darwin64", "x86_64-darwin", ".dylib"),
    "aarch64-darwin": ("aarch64-macos", None, "aarch64-darwin", ".dylib"),
}
GLIBC_FLOOR = (2, 17)

# The Windows DLLs: compiled against MinGW-w64's headers for the UCRT (the include folders and macros zig's own
# driver would use for the target, asked with -###), linked with no startup files and no entry point against
# ucrtbase.dll, plus compiler-rt for the stack probes of large frames (___chkstk_ms). snprintf and vsnprintf,
# inline in the UCRT's headers, come from the FMU's own fmi/ucrt_stdio.c (compiled under PCW_UCRT_ONLY).
WINDOWS_UCRT_ONLY = ("-nostdlib", "-rtlib=compiler-rt", "-DPCW_UCRT_ONLY", "-Wl,--no-entry")
WINDOWS_LIBS = ("-lucrtbase",)
NO_COMPILER_RT = ("-rtlib=none",)


class BuildError(PcwError):
    """The FMUs could not be built (a missing tool, a compiler error)."""

    exit_code = 4


class PlatformError(BuildError):
    """A bad --platforms value: bad input (exit 2), not a failed build."""

    exit_code = 2


def zig_command() -> list[str] | None:
    """The zig driver of the ``ziglang`` package (``python -m ziglang``), or None when it is not installed."""
    try:
        import ziglang  # noqa: F401  (the PyPI wheel that ships the zig toolchain)
    except ImportError:
        return None
    return [sys.executable, "-m", "ziglang"]


def _zig_version() -> str:
    try:
        from importlib.metadata import version

        return version("ziglang")
    except Exception:  # not installed: the native build only
        return ""


@functools.lru_cache(maxsize=None)
def libc_headers(platform: str) -> tuple[str, ...]:
    """The include folders (-isystem) and macros (-D) zig's driver passes for ``platform``'s C library: what a
    build with -nostdlib, which drops them, needs to compile against the same headers."""
    zig = zig_command()
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "probe.c"
        probe.write_text("int probe;\n")
        proc = subprocess.run([*zig, "cc", "-###", "-target", PLATFORMS[platform][0], "-c", str(probe),
                               "-o", str(Path(tmp) / "probe.o")], capture_output=True, text=True)
    args = [a.strip('"') for line in proc.stderr.splitlines() if "-cc1" in line for a in shlex.split(line)]
    flags = []
    for flag, value in zip(args, args[1:]):
        if flag == "-isystem" and "libc" in Path(value).parts:
            flags.append(f"-isystem{value}")
        elif flag == "-D" and value not in ("NDEBUG", "__CRT__NO_INLINE"):
            flags.append(f"-D{value}")  # __CRT__NO_INLINE would turn isnan, isfinite, ... into support-library calls
    if not any(f.startswith("-isystem") for f in flags):
        raise BuildError(f"pcw fmu build: could not read the C library headers zig uses for {platform} from "
                         f"'zig cc -###' (exit {proc.returncode}): {proc.stderr.strip()[-300:]}")
    return tuple(flags)


def available_platforms() -> list[str]:
    """What this machine can build: every cross platform with zig, else the native build only."""
    return list(PLATFORMS) if zig_command() else ["native"]


def parse_platforms(text: str | None) -> list[str]:
    """``--platforms`` (comma-separated names, ``all`` or ``default``) -> a list, naming a bad entry."""
    if text is None or text == "default":
        return available_platforms()
    names = list(PLATFORMS) if text == "all" else [p.strip() for p in text.split(",") if p.strip()]
    known = list(PLATFORMS) + ["native"]
    for name in names:
        if name not in known:
            raise PlatformError(f"pcw fmu build: --platforms: unknown platform {name!r} (known: "
                                f"{', '.join(known)}, all, default)")
    if not names:
        raise PlatformError("pcw fmu build: --platforms: no platform given")
    if any(n != "native" for n in names) and zig_command() is None:
        raise BuildError("pcw fmu build: --platforms " + ",".join(names) + " needs the zig cross compiler: "
                         "pip install ziglang (or build --platforms native)")
    return names


def _run(cmd, what: str, cwd=None) -> None:
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
    if proc.returncode != 0:
        tail = "\n".join(proc.stdout.strip().splitlines()[-25:])
        raise BuildError(f"pcw fmu build: {what} failed (exit {proc.returncode}):\n{tail}")


def _zip(fmu: Path, files: dict[str, bytes]) -> None:
    """A reproducible zip: sorted entries, fixed timestamps and permissions."""
    fmu.parent.mkdir(parents=True, exist_ok=True)
    tmp = fmu.with_suffix(fmu.suffix + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for arcname in sorted(files):
            info = zipfile.ZipInfo(arcname, _FIXED_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, files[arcname])
    os.replace(tmp, fmu)


# --- the internal symbols of a model, prefixed per model --------------------------------------------------------
def _same_in_both_versions(work: Path) -> set[str]:
    """The files of the FMI 2 and FMI 3 trees that compile alike: the same bytes in both, and no #include of a
    file that differs between them, directly or through another header."""
    trees = [work / "fmi2", work / "fmi3"]
    names = {p.name for tree in trees for p in tree.iterdir() if p.suffix in (".c", ".h")}
    text = {n: [(t / n).read_bytes() if (t / n).is_file() else None for t in trees] for n in names}
    differs = {n for n, (a, b) in text.items() if a != b}
    includes = {n: set(re.findall(rb'#\s*include\s*"([^"]+)"', a or b or b"")) for n, (a, b) in text.items()}
    changed = True
    while changed:
        tainted = {n for n, inc in includes.items() if n not in differs and {i.decode() for i in inc} & differs}
        changed = bool(tainted)
        differs |= tainted
    return names - differs


def _external_symbols(name: str, work: Path) -> list[str]:
    """Every external symbol the model's translation units define (compiled once here, read with nm), except
    the FMI API: the names its prefix header renames."""
    nm = shutil.which("nm")
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("cc") or shutil.which("gcc")
    if nm is None or cc is None:
        raise BuildError("pcw fmu build: nm and a C compiler are needed to list the internal symbols: install "
                         "them (Debian/Ubuntu: apt-get install gcc binutils)")
    found: set[str] = set()
    same = _same_in_both_versions(work)
    for version in (2, 3):
        src = work / f"fmi{version}"
        for unit in units(name, version, FMU_SRC):
            if version == 3 and unit in same:
                continue  # compiled from the same text with the same headers for FMI 2: the same symbols
            obj = src / (unit + ".o")
            _run([cc, "-std=c99", "-c", "-O0", "-w", "-o", str(obj), str(src / unit)], f"{name}: listing {unit}")
            out = subprocess.run([nm, "-g", "--defined-only", "-P", str(obj)], capture_output=True, text=True,
                                 check=True).stdout
            for line in out.splitlines():
                sym = line.split()[0]
                if not re.match(r"fmi[23][A-Z]", sym):
                    found.add(sym)
    return sorted(found)


def prefix_header(name: str, symbols: list[str]) -> str:
    lines = [f"/* {name}_prefix.h: every external symbol of {name}'s sources except the FMI API, renamed",
             f"   {name}_..., so that several source FMUs link into one program (the FMI functions take",
             "   FMI2_FUNCTION_PREFIX / FMI3_FUNCTION_PREFIX, as the standard headers define). Included first by",
             "   each compiled file of sources/. Generated by pcwmodel.fmu from the sources; do not edit. */",
             f"#ifndef {name.upper()}_PREFIX_H", f"#define {name.upper()}_PREFIX_H"]
    lines += [f"#define {s} {name}_{s}" for s in symbols]
    lines += [f"#endif /* {name.upper()}_PREFIX_H */", ""]
    return "\n".join(lines)


EXPORTS_MAP = "/* ELF linkers (GNU ld, lld): export the FMI API only. */\n{\n  global: fmi2*; fmi3*;\n  local: *;\n};\n"
EXPORTS_DARWIN = "_fmi2*\n_fmi3*\n"


def link_flags(platform: str, src: str = "sources/src") -> list[str]:
    """What hides the internal symbols of a shared library on each platform (documented in sources/README.md)."""
    if platform.endswith("linux"):
        return ["-shared", "-fPIC", f"-Wl,--version-script={src}/exports.map"]
    if platform.endswith("darwin"):
        return ["-shared", f"-Wl,-exported_symbols_list,{src}/exports.txt"]
    return ["-shared"]  # Windows: a DLL exports only what is declared __declspec(dllexport): the FMI API


def sources_readme(name: str, version: int, files: list[str]) -> str:
    listed = " ".join(f"sources/{f}" for f in files)
    return f"""# {name}: building the binary from these sources

A source FMU (FMI {version}.0): C99, no dependency but the C library and libm. The files to compile are the
`{name}_*.c` files in this folder ({'listed in modelDescription.xml `<SourceFiles>`' if version == 2 else
 'listed in buildDescription.xml'}); each includes `src/{name}_prefix.h` first, which gives every internal symbol the
prefix `{name}_`, and then one file of `src/`. Compile nothing in `src/` directly.

Shared library (what `pcw fmu build` does for every shipped binary, from the FMU's root folder):

    # Linux (hidden internals: only fmi{version}* is exported)
    cc {' '.join(CFLAGS)} -shared -fPIC -Wl,--version-script=sources/src/exports.map \\
       -o binaries/{PLATFORMS['x86_64-linux'][version == 3 and 2 or 1]}/{name}.so {listed} -lm
    # macOS
    cc {' '.join(CFLAGS)} -shared -Wl,-exported_symbols_list,sources/src/exports.txt \\
       -Wl,-install_name,@rpath/{name}.dylib -o binaries/{'x86_64-darwin' if version == 3 else 'darwin64'}/{name}.dylib {listed}
    # Windows (MinGW or clang; a DLL exports only the __declspec(dllexport) FMI API)
    cc {' '.join(CFLAGS)} -shared -o binaries/{'x86_64-windows' if version == 3 else 'win64'}/{name}.dll {listed}
    # Windows, as the shipped DLL: the UCRT alone, no C runtime startup (zig cc with MinGW-w64's headers; the
    # -isystem folders and -D macros `zig cc -### -target x86_64-windows-gnu` shows, less __CRT__NO_INLINE)
    zig cc -target x86_64-windows-gnu {' '.join(CFLAGS)} {' '.join(WINDOWS_UCRT_ONLY)} -isystem... -D... \\
       -shared -s -o binaries/{'x86_64-windows' if version == 3 else 'win64'}/{name}.dll {listed} {' '.join(WINDOWS_LIBS)}
    # Windows, MSVC
    cl /O2 /fp:precise /LD /Fe:binaries\\{'x86_64-windows' if version == 3 else 'win64'}\\{name}.dll sources\\{name}_*.c

fmpy builds it the same way: `fmpy.build.build_platform_binary(unzipped_fmu_folder)` compiles the listed files
with CMake.

Static linking with other FMUs (FMI {version}.0 section on source code FMUs): define the FMI function prefix,

    cc -std=c99 -O2 -DFMI{version}_FUNCTION_PREFIX={name}_ -c sources/{name}_*.c

and call `{name}_fmi{version}Instantiate`, ... . Internal symbols already carry `{name}_`, so the objects of
several FMUs (PCWBase and PCWController, say) link into one program.

`-ffp-contract=off` keeps products and sums unfused (no fused multiply-add), so every platform computes the
same numbers; `-fvisibility=hidden` with the export list leaves only the FMI API visible.
"""


# --- building ---------------------------------------------------------------------------------------------
def _stage(name: str, version: int, gen_dir: Path, prefix: str | None) -> dict[str, bytes]:
    """The sources/ tree of one FMU: arcname (inside the FMU) -> bytes."""
    files: dict[str, bytes] = {}
    for arc, path in source_files(name, version, FMU_SRC).items():
        files[f"sources/src/{arc}"] = path.read_bytes()
    files[f"sources/src/{name}_vars.h"] = (gen_dir / f"{name}_vars.h").read_bytes()
    if prefix is not None:
        files[f"sources/src/{name}_prefix.h"] = prefix.encode()
    # musl's licence travels with its sources and in the FMU's documentation (FMI 3: documentation/licenses/).
    musl_copyright = (FMU_SRC / "core" / "musl" / "COPYRIGHT").read_bytes()
    files["sources/src/musl_COPYRIGHT"] = musl_copyright
    files["documentation/licenses/musl.txt"] = musl_copyright
    files["sources/src/exports.map"] = EXPORTS_MAP.encode()
    files["sources/src/exports.txt"] = EXPORTS_DARWIN.encode()
    wrappers = [wrapper_name(name, u) for u in units(name, version, FMU_SRC)]
    for unit in units(name, version, FMU_SRC):
        files[f"sources/{wrapper_name(name, unit)}"] = wrapper_text(name, unit).encode()
    files["sources/README.md"] = sources_readme(name, version, wrappers).encode()
    if version == 3:
        files["sources/buildDescription.xml"] = (gen_dir / "fmi3" / name / "buildDescription.xml").read_bytes()
    return files


def _compile_tree(name: str, staged: dict[int, dict[str, bytes]]) -> Path:
    """The folder both FMI versions of ``name`` compile in: the union of their sources/ (every file of it the
    same in both, or only in one), under a name of its content, flags and compiler. zig caches each object by
    its source's path and content, so the units FMI 2 and FMI 3 share compile once per platform, and a later
    build of the same sources compiles nothing."""
    sources: dict[str, bytes] = {}
    for files in staged.values():
        for arc, data in files.items():
            if not arc.startswith("sources/") or arc in ("sources/README.md", "sources/buildDescription.xml"):
                continue
            if sources.setdefault(arc, data) != data:
                raise BuildError(f"pcw fmu build: {name}: {arc} differs between FMI 2 and FMI 3")
    digest = hashlib.sha256(repr((sorted((k, hashlib.sha256(v).hexdigest()) for k, v in sources.items()),
                                  CFLAGS, EXPORTS_MAP, WINDOWS_UCRT_ONLY, WINDOWS_LIBS,
                                  _zig_version())).encode()).hexdigest()[:20]
    tree = stage_root() / f"{name}-{digest}"
    _write_tree(tree, sources)
    return tree


def _write_tree(root: Path, files: dict[str, bytes]) -> None:
    for arc, data in files.items():
        path = root / arc
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_bytes() != data:
            path.write_bytes(data)


def _zig_binary(zig: list[str], platform: str, name: str, version: int, tree: Path) -> tuple[str, Path]:
    target, dir2, dir3, ext = PLATFORMS[platform]
    folder = dir2 if version == 2 else dir3
    out = tree / "binaries" / f"fmi{version}" / folder / f"{name}{ext}"
    out.parent.mkdir(parents=True, exist_ok=True)
    wrappers = [f"sources/{wrapper_name(name, u)}" for u in units(name, version, FMU_SRC)]
    cmd = [*zig, "cc", "-target", target, *CFLAGS, *link_flags(platform), "-o", str(out), *wrappers]
    # No build folder may end up in a binary, so the same sources give the same bytes on every machine: a
    # dylib's install name is its rpath name, not its output path; a DLL gets no PDB record (-s).
    # compiler-rt: only the DLLs call into it (___chkstk_ms, the stack probe of large frames). The Linux and
    # macOS binaries are the same without it (byte for byte on Linux, the same code and symbols on macOS), so
    # zig does not build it for them; a builtin the code ever comes to need fails their link (-z defs on
    # Linux; Apple's linker refuses undefined symbols by default) instead of failing at load time.
    if platform.endswith("linux"):
        cmd.extend(["-lm", *NO_COMPILER_RT, "-Wl,-z,defs"])
    elif platform.endswith("darwin"):
        cmd.extend([f"-Wl,-install_name,@rpath/{name}{ext}", *NO_COMPILER_RT])
    elif platform.endswith("windows"):
        cmd[len(zig) + 3:len(zig) + 3] = [*WINDOWS_UCRT_ONLY, *libc_headers(platform)]
        cmd.extend([*WINDOWS_LIBS, "-s"])
    # The staged tree is named by its sources, flags and compiler: a binary it already holds, marked as finished
    # by this very command, is that build's, so a rebuild of unchanged sources runs no compiler at all.
    done = out.with_name(out.name + ".built")
    command = " ".join(cmd[len(zig):]) + "\n"
    if done.is_file() and out.is_file() and done.read_text() == command:
        return f"binaries/{folder}/{name}{ext}", out
    done.unlink(missing_ok=True)
    _run(cmd, f"{name} (FMI {version}) for {platform}", cwd=tree)
    done.write_text(command)
    for extra in out.parent.glob(f"{name}.*"):  # zig's import library and debug database stay out of the FMU
        if extra.suffix in (".lib", ".pdb"):
            extra.unlink()
    return f"binaries/{folder}/{name}{ext}", out


def _tool_check() -> str:
    from ..cengine.build import require_tools  # one tool check for the C engine and the native FMU build

    return require_tools("pcw fmu build", BuildError)


def _cmake_native(names, build_dir: Path, gen_dir: Path) -> dict[tuple[str, int], dict[str, Path]]:
    cmake = _tool_check()
    _run([cmake, "-S", str(FMU_SRC), "-B", str(build_dir / "cmake"), "-DCMAKE_BUILD_TYPE=Release",
          f"-DFMU_GENERATED_DIR={gen_dir}", "-DPCW_BUILD_TESTS=OFF", f"-DPython3_EXECUTABLE={sys.executable}"],
         "CMake configure")
    targets = [f"{n}_fmi{v}" for n in names for v in (2, 3)]
    _run([cmake, "--build", str(build_dir / "cmake"), "--parallel", "2", "--target", *targets], "compile")
    got = {}
    for name in names:
        for version in (2, 3):
            tree = build_dir / "cmake" / "fmi" / f"fmi{version}" / name
            libs = {lib.relative_to(tree).as_posix(): lib for lib in sorted((tree / "binaries").rglob(f"{name}.*"))}
            if not libs:
                raise BuildError(f"pcw fmu build: no binary of {name} (FMI {version}) under {tree}")
            got[name, version] = libs
    return got


def build_fmus(out_dir, *, build_dir=None, models=None, platforms=None, quiet=True) -> list[Path]:
    """Build every FMU (or ``models``) as FMI 2 and FMI 3 into ``out_dir``; returns the .fmu and .ssp paths.

    ``platforms``: names of PLATFORMS and/or ``native`` (default: what this machine can build). ``build_dir``
    (default ``out_dir/build``) keeps the staged trees; zig caches its objects, so a second build is quick.
    Builds that share a stage cache (two shells, two test processes) run one at a time (``stage_lock``).
    """
    with stage_lock():
        return _build_fmus(out_dir, build_dir=build_dir, models=models, platforms=platforms, quiet=quiet)


@contextlib.contextmanager
def stage_lock():
    """An exclusive lock on the stage cache (``stage_root()/.lock``, flock): a build writes and compiles the
    staged trees that every other build of the same sources reads. Released when the process ends, however
    it ends. Where flock is missing (Windows) builds are not serialised."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(stage_root() / ".lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _build_fmus(out_dir, *, build_dir=None, models=None, platforms=None, quiet=True) -> list[Path]:
    if not (FMU_SRC / "CMakeLists.txt").is_file():
        raise BuildError(f"pcw fmu build: the C sources are not at {FMU_SRC}: build from a clone of the repository "
                         "(pip install -e .)")
    platforms = list(platforms) if platforms else available_platforms()
    if any(p != "native" for p in platforms):
        parse_platforms(",".join(platforms))
    if "native" in platforms:
        _tool_check()
    out_dir = Path(out_dir).resolve()
    build_dir = Path(build_dir).resolve() if build_dir else out_dir / "build"
    gen_dir = build_dir / "generated"
    write_generated(gen_dir, FMU_SRC)
    names = list(models or MODELS)
    unknown = [n for n in names if n not in MODELS]
    if unknown:
        raise BuildError(f"pcw fmu build: unknown model {unknown[0]!r} (known: {', '.join(MODELS)})")
    native = _cmake_native(names, build_dir, gen_dir) if "native" in platforms else {}
    zig = zig_command()
    written = []
    jobs = []  # (fmu path, files, [(platform, version, tree)])
    for name in names:
        # The prefix header lists the symbols of the sources as staged without it.
        work = build_dir / "symbols" / name
        for version in (2, 3):
            _write_tree(work / f"fmi{version}", {k[len("sources/src/"):]: v for k, v in
                                                   _stage(name, version, gen_dir, None).items()
                                                   if k.startswith("sources/src/")})
        prefix = prefix_header(name, _cached_symbols(name, work))
        staged = {version: _stage(name, version, gen_dir, prefix) for version in (2, 3)}
        tree = _compile_tree(name, staged)
        for version, files in staged.items():
            files["modelDescription.xml"] = (gen_dir / f"fmi{version}" / name / "modelDescription.xml").read_bytes()
            files["documentation/index.html"] = index_html(MODELS[name](), version, generation_date()).encode()
            for arc, lib in native.get((name, version), {}).items():
                files[arc] = lib.read_bytes()
            targets = [p for p in platforms if p != "native" and not (version == 2 and PLATFORMS[p][1] is None)]
            jobs.append((out_dir / f"fmi{version}" / f"{name}.fmu", files, [(p, name, version, tree) for p in targets]))
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:  # zig runs its own processes: two at a time
        futures = [[pool.submit(_zig_binary, zig, *t) for t in targets] for _, _, targets in jobs]
        for (fmu, files, targets), done in zip(jobs, futures):
            for (platform, name, version, _), future in zip(targets, done):
                arc, lib = future.result()
                files[arc] = lib.read_bytes()
                if not quiet:
                    print(f"  {name} FMI {version} {platform}", file=sys.stderr)
            _zip(fmu, files)
            written.append(fmu)
            if not quiet:
                print(fmu)
    if {"PCWBase", "PCWController"} <= set(names):
        from .ssp import write_pcwsystem_ssp

        ssp = write_pcwsystem_ssp(out_dir / "PCWSystem.ssp", out_dir / "fmi2" / "PCWBase.fmu",
                                  out_dir / "fmi2" / "PCWController.fmu")
        written.append(ssp)
        if not quiet:
            print(ssp)
    return written


def stage_root() -> Path:
    """Where staged source trees and their binaries live between builds (PCW_FMU_CACHE, else the user cache)."""
    root = os.environ.get("PCW_FMU_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                           os.path.expanduser("~/.cache"), "pcw-omnibase", "fmu")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _cached_symbols(name: str, work: Path) -> list[str]:
    """The symbol list, recomputed only when the sources change (kept in the staging cache, so a build into a
    new folder lists nothing again)."""
    digest = hashlib.sha256()
    for path in sorted(work.rglob("*")):
        if path.is_file() and path.suffix in (".c", ".h"):
            digest.update(path.name.encode() + path.read_bytes())
    cache = stage_root() / f"symbols-{name}-{digest.hexdigest()[:16]}.txt"  # shared by every output folder
    if cache.is_file():
        return cache.read_text().split()
    symbols = _external_symbols(name, work)
    cache.write_text("\n".join(symbols) + "\n")
    return symbols


def cmd_fmu_build(args) -> int:
    try:
        build_fmus(args.out, platforms=parse_platforms(args.platforms), quiet=False)
    except BuildError as exc:
        print(exc, file=sys.stderr)
        return exc.exit_code
    return 0


def add_commands(subparsers) -> None:
    """Register ``pcw fmu build --out DIR [--platforms LIST]`` on the CLI's subparsers."""
    p = subparsers.add_parser("fmu", help="build the FMI 2.0 / 3.0 co-simulation FMUs")
    sub = p.add_subparsers(dest="fmu_command", required=True, metavar="FMU_COMMAND")
    b = sub.add_parser("build", help="generate, compile and zip DIR/fmi2/*.fmu, DIR/fmi3/*.fmu and DIR/PCWSystem.ssp")
    b.add_argument("--out", default="pcw-fmus", help="output folder (default ./pcw-fmus)")
    b.add_argument("--platforms", default=None,
                   help="comma-separated: " + ", ".join(PLATFORMS) + ", native (CMake and this machine's compiler); "
                        "'all' for the four zig platforms; default: every platform this machine can build "
                        "(all four with the ziglang package, else native)")
    b.set_defaults(func=cmd_fmu_build)
