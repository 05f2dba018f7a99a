#!/usr/bin/env bash
# Install the system packages the test suite needs, when they are missing and we are root: Debian's chromium
# and chromium-driver (the dashboard's end-to-end test drives a headless browser; nothing downloads a browser of
# its own), and the C/FMU toolchain (gcc, cmake, valgrind, clang with libFuzzer, a JDK and Maven, Wine and
# MinGW-w64 GCC). Without root or apt-get it says what is missing and exits 0; the tests that need a missing
# package then say which.
set -euo pipefail

packages=()
# telemetry: the dashboard's browser test and the TLS test's tools
command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || packages+=(chromium)
command -v chromedriver >/dev/null 2>&1 || [ -x /usr/bin/chromedriver ] || packages+=(chromium-driver)
command -v openssl >/dev/null 2>&1 || packages+=(openssl)
# the C core and the FMUs: compiler and CMake, valgrind, clang's libFuzzer, the Java FMU importers
command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || packages+=(gcc)
command -v cmake >/dev/null 2>&1 || packages+=(cmake)
command -v valgrind >/dev/null 2>&1 || packages+=(valgrind)
command -v clang >/dev/null 2>&1 || command -v clang-14 >/dev/null 2>&1 || packages+=(clang-14)
ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1 || packages+=(libclang-rt-14-dev)
command -v java >/dev/null 2>&1 || packages+=(default-jdk-headless)
command -v mvn >/dev/null 2>&1 || packages+=(maven)
# the Windows FMU binaries run in our own importer under Wine, which Debian's MinGW-w64 GCC compiles; readelf,
# nm and objdump check and list symbols
command -v wine >/dev/null 2>&1 || packages+=(wine wine64)
command -v x86_64-w64-mingw32-gcc >/dev/null 2>&1 || packages+=(gcc-mingw-w64-x86-64-win32)
command -v readelf >/dev/null 2>&1 || packages+=(binutils)

if [ ${#packages[@]} -eq 0 ]; then
    echo "install-test-deps: nothing to install"
    exit 0
fi
if [ "$(id -u)" != "0" ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "install-test-deps: missing ${packages[*]} (needs root and apt-get); the tests that use them will skip"
    exit 0
fi
echo "install-test-deps: apt-get install ${packages[*]}"
export DEBIAN_FRONTEND=noninteractive

# Another apt or dpkg (unattended upgrades, a second install) may hold the lock: apt-get waits for it up to
# LOCK_TIMEOUT_S (its DPkg::Lock::Timeout), and a failed attempt is retried once after a pause.
LOCK_TIMEOUT_S=${PCW_APT_LOCK_TIMEOUT_S:-300}
apt_get() {
    apt-get -o DPkg::Lock::Timeout="$LOCK_TIMEOUT_S" "$@"
}
attempt() {
    apt_get update -qq && apt_get install -y -qq --no-install-recommends "${packages[@]}"
}
if ! attempt; then
    echo "install-test-deps: apt-get failed; retrying once in 20 s" >&2
    sleep "${PCW_APT_RETRY_PAUSE_S:-20}"
    attempt
fi
