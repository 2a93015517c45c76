#!/usr/bin/env bash
# Build stages/_native.so, the compiled decode/encode kernels (optional: without a C compiler
# animz runs on numpy alone, slower, with the same output). -fwrapv: signed overflow wraps as
# in numpy, so even corrupt input gives the numpy path's integers.
set -euo pipefail
cd "$(dirname "$0")/.."
CC="${CC:-cc}"
if ! command -v "$CC" >/dev/null 2>&1; then
  echo "animz: no C compiler ($CC); native kernels not built, numpy path only" >&2
  exit 0
fi
# -std=c99 keeps floating-point contraction off (no FMA): every float result is the IEEE one
# numpy computes, whatever -march allows; the library is built where it runs, so native.
FLAGS="-O3 -std=c99 -Wall -Wextra -fwrapv -fPIC -shared"
"$CC" $FLAGS -march=native -o stages/_native.so.tmp stages/native.c -lm 2>/dev/null \
  || "$CC" $FLAGS -o stages/_native.so.tmp stages/native.c -lm
mv stages/_native.so.tmp stages/_native.so
echo "native kernels built: stages/_native.so"
