#!/usr/bin/env bash
# Build the OpenSubdiv Loop oracle binary: benchmarks/opensubdiv/build/osd_loop
#
# Needs OpenSubdiv >= 3.5 headers and libosdCPU (Debian: apt-get install libosd-dev).
# Exit codes: 0 ok, 3 OpenSubdiv headers/library or compiler missing, other = compile error.
# Environment overrides: CXX (default g++), OSD_PREFIX (default /usr).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
CXX="${CXX:-g++}"
OSD_PREFIX="${OSD_PREFIX:-/usr}"
inc="$OSD_PREFIX/include"

if ! command -v "$CXX" >/dev/null 2>&1; then
    echo "build.sh: C++ compiler '$CXX' not found (install g++)." >&2
    exit 3
fi
if [ ! -f "$inc/opensubdiv/far/patchTable.h" ]; then
    echo "build.sh: OpenSubdiv headers not found under $inc/opensubdiv" \
         "(Debian/Ubuntu: apt-get install libosd-dev; or set OSD_PREFIX)." >&2
    exit 3
fi
libdir=""
for d in "$OSD_PREFIX/lib" "$OSD_PREFIX/lib64" "$OSD_PREFIX/lib/x86_64-linux-gnu" \
         "$OSD_PREFIX/lib/aarch64-linux-gnu"; do
    if compgen -G "$d/libosdCPU.so*" >/dev/null || [ -f "$d/libosdCPU.a" ]; then
        libdir="$d"; break
    fi
done
if [ -z "$libdir" ]; then
    echo "build.sh: libosdCPU not found under $OSD_PREFIX/lib*" \
         "(Debian/Ubuntu: apt-get install libosd-dev; or set OSD_PREFIX)." >&2
    exit 3
fi

mkdir -p "$here/build"
# -O2 as the baseline optimisation level; NDEBUG removes OpenSubdiv's inline
# asserts from the hot loop (inputs are validated explicitly instead).
"$CXX" -std=c++14 -O2 -DNDEBUG -Wall -Wextra \
    -I"$inc" "$here/osd_loop.cpp" \
    -L"$libdir" -Wl,-rpath,"$libdir" -losdCPU \
    -o "$here/build/osd_loop"
echo "built $here/build/osd_loop"
