#!/usr/bin/env bash
# Builds the libFuzzer harnesses (ASan + UBSan, clang) in build-fuzz/ at the repo root and runs each
# for SECONDS_PER_HARNESS (default 30) on a copy of its seed corpus, so the repo is never modified.
# Exits non-zero when a harness crashes, leaks, times out, runs out of memory, or a recorded crash
# input (tests/fuzz/crashes/) still fails. The last line is "N passed, M failed".
#   tests/fuzz/run.sh [SECONDS_PER_HARNESS]
# Environment: FUZZ_HARNESSES="fuzz_obj fuzz_ply" to run a subset; FUZZ_JOBS (build -j, default 2).
set -u
SECS="${1:-30}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
BUILD="$ROOT/build-fuzz"
ALL="fuzz_protocol fuzz_obj fuzz_ply fuzz_gltf fuzz_stl fuzz_wire"
HARNESSES="${FUZZ_HARNESSES:-$ALL}"
t0=$(date +%s)

count() { echo "$#"; }
fail_all() { echo "$1" >&2; echo "0 passed, $(count $HARNESSES) failed"; exit 1; }

for tool in clang clang++ cmake; do
  command -v "$tool" >/dev/null ||
    fail_all "run.sh: $tool not found (apt-get install -y clang libclang-rt-14-dev cmake)"
done

if [ ! -f "$BUILD/CMakeCache.txt" ]; then
  cmake -S "$HERE" -B "$BUILD" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang >"$BUILD.configure.log" 2>&1 ||
    { cat "$BUILD.configure.log" >&2; fail_all "run.sh: configure failed"; }
  mv "$BUILD.configure.log" "$BUILD/configure.log"
fi
cmake --build "$BUILD" -j"${FUZZ_JOBS:-2}" >"$BUILD/build.log" 2>&1 ||
  { tail -40 "$BUILD/build.log" >&2; fail_all "run.sh: build failed (log: $BUILD/build.log)"; }
echo "built in $(( $(date +%s) - t0 )) s"

SUPP=""
[ -s "$HERE/lsan.supp" ] && SUPP=":suppressions=$HERE/lsan.supp"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:symbolize=1:allocator_may_return_null=1"
export LSAN_OPTIONS="print_suppressions=0$SUPP"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"

dict_of() {
  case "$1" in
    fuzz_protocol) echo "$HERE/dict/json.dict" ;;
    fuzz_obj) echo "$HERE/dict/obj.dict" ;;
    fuzz_ply) echo "$HERE/dict/ply.dict" ;;
    fuzz_gltf) echo "$HERE/dict/gltf.dict" ;;
    fuzz_stl) echo "$HERE/dict/stl.dict" ;;
    *) echo "" ;;
  esac
}

# Recorded crash inputs (crashes/<harness>-*.b64 or .hex) decoded for the replay step.
decode_crashes() {  # harness outdir
  local f n=0
  mkdir -p "$2"
  for f in "$HERE/crashes/$1"-*.b64 "$HERE/crashes/$1"-*.hex; do
    [ -f "$f" ] || continue
    case "$f" in
      *.b64) base64 -d "$f" >"$2/$(basename "$f" .b64)" ;;
      *.hex) xxd -r -p "$f" >"$2/$(basename "$f" .hex)" ;;
    esac
    n=$((n + 1))
  done
  echo "$n"
}

passed=0
failed=0
printf '%-14s %10s %9s %7s %9s  %s\n' harness execs "exec/s" crashes replayed result
for h in $HARNESSES; do
  bin="$BUILD/$h"
  work="$BUILD/corpus-work/$h"
  art="$BUILD/artifacts/$h"
  log="$BUILD/logs/$h.log"
  rm -rf "$work" "$art" "$BUILD/replay/$h"
  mkdir -p "$work" "$art" "$BUILD/logs"
  [ -d "$HERE/corpus/$h" ] && cp -r "$HERE/corpus/$h/." "$work/"
  ok=1
  # 1. Replay recorded crash inputs: they must not fail any more.
  nrep=$(decode_crashes "$h" "$BUILD/replay/$h")
  if [ "$nrep" -gt 0 ]; then
    if ! "$bin" -timeout=10 -rss_limit_mb=2048 "$BUILD/replay/$h"/* >"$BUILD/logs/$h.replay.log" 2>&1; then
      ok=0
      echo "  $h: a recorded crash input still fails (log: $BUILD/logs/$h.replay.log)" >&2
    fi
  fi
  # 2. Fuzz for SECS seconds.
  dict=$(dict_of "$h")
  # A fixed seed: every run explores the same sequence of inputs (a slower machine a prefix of
  # it), so the test command gives the same verdict each time on the same code.
  args=(-seed=1 -max_total_time="$SECS" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1
        -artifact_prefix="$art/")
  [ -n "$dict" ] && [ -f "$dict" ] && args+=(-dict="$dict")
  "$bin" "${args[@]}" "$work" >"$log" 2>&1
  rc=$?
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  if [ -z "$execs" ]; then  # killed before the final stats: take the last progress line
    execs=$(grep -o '#[0-9]*' "$log" | tail -1 | tr -d '#')
  fi
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  crashes=$(find "$art" -type f | wc -l)
  [ "$rc" -ne 0 ] || [ "$crashes" -gt 0 ] && ok=0
  if [ "$ok" -eq 1 ]; then
    result=ok; passed=$((passed + 1))
  else
    result="FAILED (rc $rc, log $log)"; failed=$((failed + 1))
    for a in "$art"/*; do [ -f "$a" ] && echo "  $h: artifact $a" >&2; done
    grep -m3 -E '^(==[0-9]+==ERROR|SUMMARY|.*runtime error|mesh contract|fuzz_[a-z]+:)' "$log" | sed 's/^/  /' >&2
  fi
  printf '%-14s %10s %9s %7s %9s  %s\n' "$h" "${execs:-?}" "${rate:-?}" "$crashes" "$nrep" "$result"
done
echo "total $(( $(date +%s) - t0 )) s"
echo "$passed passed, $failed failed"
[ "$failed" -eq 0 ]
