#!/usr/bin/env bash
# Fuzz the public API of one generated controller with libFuzzer (tests/c/fuzz_harness.c).
#
#   benchmarks/fuzz.sh BACKEND SECONDS        BACKEND: nlp or rti
#   benchmarks/fuzz.sh BACKEND replay         every input of tests/c/fuzz_corpus once, no fuzzing
#
# Environment:
#   PACGEN_FUZZ_SPEC   a TOML path or a built-in name (default paper_input)
#   PACGEN_FUZZ_MODE   asan: ASan + UBSan, -O1 (memory errors; default); fast: -O2 + UBSan (throughput)
#   PACGEN_FUZZ_QP     rti only: the QP solver (`pacgen build --qp`, default the build's default)
#   PACGEN_FUZZ_SOLVER nlp only: the SQP (`pacgen build --solver`, default the build's default)
#   PACGEN_FUZZ_BOUND  "QPS ITERATIONS": the worst-case bound every fuzzed solve is checked against
#                      (QPs per solve, interior-point iterations per QP); default the header's
#                      <prefix>_WCET_MAX_QPS and <prefix>_WCET_QP_MAX_ITER when it states them, else
#                      none (every solve is then checked against its budget only)
#   PACGEN_FUZZ_COVERAGE 0: no source coverage report (it rebuilds the controller with clang's coverage)
#   PACGEN_FUZZ_JOBS   parallel fork-mode jobs (default 1)
#   PACGEN_FUZZ_DIR    work folder (default: a new temporary one); the corpus grows in DIR/corpus,
#                      findings go to DIR/artifacts
#   PACGEN_PYTHON      the Python with pacgen installed (default: .venv/bin/python of this checkout)
#
# Builds the controller of the spec (`pacgen build --no-validate`), compiles it and the harness with
# clang, fuzzes in fork mode (a slow or crashing input ends one child, not the run) starting from the
# committed seed corpus tests/c/fuzz_corpus (inputs that run faster are mutated more often:
# -entropic_scale_per_exec_time; the slow ones stay in the corpus), and prints executions, exec/s, coverage (libFuzzer's edges
# and features; with llvm-cov also source coverage of the final corpus), the slowest solve (budget
# units and seconds) and its ratio to the nominal median solve. Minimize a grown corpus into the
# committed one with `DIR/fuzz -merge=1 -use_counters=0 tests/c/fuzz_corpus DIR/corpus` (keeps only
# inputs that add edges). Exits 0 when nothing was found, 1 on any finding (crash,
# sanitizer report, invariant violation, timeout, out of memory), 2 on bad arguments.
set -euo pipefail

usage() { echo "usage: $0 nlp|rti SECONDS|replay" >&2; exit 2; }
[ $# -eq 2 ] || usage
backend=$1 seconds=$2
case "$backend" in nlp|rti) ;; *) echo "fuzz.sh: BACKEND must be nlp or rti, got '$backend'" >&2; exit 2 ;; esac
[[ "$seconds" =~ ^[1-9][0-9]*$ ]] || [ "$seconds" = replay ] \
    || { echo "fuzz.sh: SECONDS must be a positive integer or replay, got '$seconds'" >&2; exit 2; }
mode=${PACGEN_FUZZ_MODE:-asan}
case "$mode" in asan|fast) ;; *) echo "fuzz.sh: PACGEN_FUZZ_MODE must be asan or fast, got '$mode'" >&2; exit 2 ;; esac
jobs=${PACGEN_FUZZ_JOBS:-1}
[[ "$jobs" =~ ^[1-9][0-9]*$ ]] || { echo "fuzz.sh: PACGEN_FUZZ_JOBS must be a positive integer" >&2; exit 2; }
spec=${PACGEN_FUZZ_SPEC:-paper_input}
qp=()
if [ -n "${PACGEN_FUZZ_QP:-}" ]; then
    [ "$backend" = rti ] || { echo "fuzz.sh: PACGEN_FUZZ_QP applies to the rti backend only" >&2; exit 2; }
    qp=(--qp "$PACGEN_FUZZ_QP")
fi
if [ -n "${PACGEN_FUZZ_SOLVER:-}" ]; then
    [ "$backend" = nlp ] || { echo "fuzz.sh: PACGEN_FUZZ_SOLVER applies to the nlp backend only" >&2; exit 2; }
    qp=(--solver "$PACGEN_FUZZ_SOLVER")
fi
bound_given=${PACGEN_FUZZ_BOUND:-}
[ -z "$bound_given" ] || [[ "$bound_given" =~ ^[1-9][0-9]*\ [1-9][0-9]*$ ]] \
    || { echo "fuzz.sh: PACGEN_FUZZ_BOUND must be two positive integers \"QPS ITERATIONS\", got '$bound_given'" >&2; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
py=${PACGEN_PYTHON:-$root/.venv/bin/python}
command -v clang >/dev/null || { echo "fuzz.sh: clang is not on PATH (Debian: apt-get install -y clang)" >&2; exit 2; }
work=${PACGEN_FUZZ_DIR:-$(mktemp -d -t pacgen-fuzz-XXXXXX)}
mkdir -p "$work/corpus" "$work/artifacts"

echo "fuzz.sh: building the $backend controller of $spec in $work" >&2
"$py" -m pacgen build "$spec" --backend "$backend" "${qp[@]}" --out "$work/build" --no-validate >"$work/build.log" 2>&1 \
    || { cat "$work/build.log" >&2; exit 2; }
dir=$(ls -d "$work"/build/*_"$backend" | head -1)
prefix=$(basename "$dir")
budget_units=$(sed -nE "s/^#define ${prefix}_BUDGET ([0-9]+)$/\1/p" "$dir/$prefix.h")
variant=$("$py" -c 'import json, sys; print(json.load(open(sys.argv[1])).get("variant", "?"))' "$dir/problem.json")
# the worst-case solve bound the harness checks every solve against (BOUND_QPS, BOUND_QP_ITERATIONS):
# given, or the header's statement of it (<prefix>_WCET_*), or none (the budget check alone)
header_qps=$(sed -nE "s/^#define ${prefix}_WCET_MAX_QPS ([0-9]+)U?L?$/\1/p" "$dir/$prefix.h")
header_iter=$(sed -nE "s/^#define ${prefix}_WCET_QP_MAX_ITER ([0-9]+)U?L?$/\1/p" "$dir/$prefix.h")
if [ -n "$bound_given" ]; then bound=$bound_given bound_from="PACGEN_FUZZ_BOUND"
elif [ -n "$header_qps" ] && [ -n "$header_iter" ]; then bound="$header_qps $header_iter" bound_from="the header's ${prefix}_WCET_*"
else bound="" bound_from="none stated by the header: each solve checked against its budget"; fi
{ [ -z "$bound" ] || echo "$bound" | awk '{print "#define BOUND_QPS " $1 "\n#define BOUND_QP_ITERATIONS " $2}'; } \
    >"$work/bound.h"
"$py" - "$dir/problem.json" >"$work/nominal.h" <<'EOF'
"""The nominal values of the harness (tests/c/fuzz_harness.c) from the controller's problem.json."""
import json
import sys

import numpy as np

p = json.load(open(sys.argv[1]))["problem"]
nu, nye = len(p["B"][0]), len(p["Sigma_y"])
u0 = np.clip(np.zeros(nu), p["u_min"], p["u_max"])
values = {"NOM_X": p["x0"], "NOM_MU": p["mu0"], "NOM_SIGMA": np.ravel(p["Sigma0"]), "NOM_Y": np.zeros(nye),
          "NOM_U": u0, "NOM_RX": p["r_x"], "NOM_RU": p["r_u"], "U_MIN": p["u_min"], "U_MAX": p["u_max"],
          "NOM_A": np.ravel(p["A"]), "NOM_B": np.ravel(p["B"]), "NOM_XE": p["xe"]}
for name, v in values.items():
    text = ", ".join("INFINITY" if x == np.inf else "-INFINITY" if x == -np.inf else repr(float(x)) for x in np.ravel(v))
    print(f"static const double {name}[] = {{{text or '0'}}};")
print(f"#define NOM_NZETA {len(p['Sigma_zeta'])}")
EOF

# every object with the fuzzer's coverage instrumentation (fuzzer-no-link), so coverage counts the controller
if [ "$mode" = asan ]; then san=(-g -O1 -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all)
else san=(-g -O2 -fsanitize=undefined -fno-sanitize-recover=all); fi
san+=(-fsanitize=fuzzer-no-link)
inc=(-I"$dir")
[ -d "$dir/osqp" ] && inc+=(-I"$dir/osqp" -I"$dir/osqp/inc/public" -I"$dir/osqp/inc/private")
rti=()
[ "$backend" = rti ] && rti=(-DPG_RTI)
# compile_cached OUT SRC FLAGS...: clang -c through a cache keyed by the source, the flags and clang's
# version and the controller's headers (PACGEN_FUZZ_CACHE, default ~/.cache/pacgen-fuzz): the generated
# CasADi source of a mid-size example is over 1 MB and takes minutes at -O2, the same for every
# campaign of that controller
cache=${PACGEN_FUZZ_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/pacgen-fuzz}
mkdir -p "$cache"
clang_version=$(clang --version | head -1)
headers=$(find "$dir" -name '*.h' | sort | xargs cat | sha256sum)  # generated headers (OSQP's workspace)
compile_cached() {
    local out=$1 src=$2 key
    shift 2
    key=$( { cat "$src"; printf '%s\n' "$clang_version" "$headers" "${@//$dir/DIR}"; } | sha256sum | cut -c1-40)
    if [ ! -f "$cache/$key.o" ]; then
        clang "$@" -c "$src" -o "$out.tmp" && mv "$out.tmp" "$cache/$key.o.$$" && mv "$cache/$key.o.$$" "$cache/$key.o"
    fi
    cp "$cache/$key.o" "$out"
}
# gen_sources: the generated solver sources of the controller, as its Makefile lists them (GEN: the CasADi
# file, the stage functions of the structured controllers, OSQP's sources)
gen_sources() {
    sed -nE 's/^GEN = (.*)$/\1/p' "$dir/Makefile" | tr ' ' '\n' | sed -e '/^$/d' -e "s|^|$dir/|"
}
# build_fuzzer OUT FLAGS...: the harness and the controller compiled with FLAGS, linked with libFuzzer.
# pacgen's own C with -Wall -Wextra -Werror; the generated CasADi and OSQP sources with warnings off
# (vendor code, as in the generated Makefile) and edge coverage only: libFuzzer's comparison tracing
# (trace-cmp) in their numeric inner loops took 80 % of the time (perf), and it guides the fuzzer by
# the decisions of the glue, which keeps it; and without debug information: the CasADi functions of a
# mid-size example have thousands of locals each (clang -O2 -g had not finished quadrotor's after 14
# CPU minutes)
build_fuzzer() {
    local out=$1 obj=$1.obj k=0 src
    shift
    mkdir -p "$obj"
    clang -std=c99 -Wall -Wextra -Werror -D_POSIX_C_SOURCE=199309L "$@" "${inc[@]}" -c "$dir/$prefix.c" \
        -o "$obj/glue.o"
    local objs=("$obj/glue.o")
    while IFS= read -r src; do
        k=$((k + 1))
        compile_cached "$obj/gen$k.o" "$src" -std=c99 -w "$@" -g0 -fno-sanitize-coverage=trace-cmp "${inc[@]}" &
        objs+=("$obj/gen$k.o")
    done < <(gen_sources)
    wait
    clang -std=c99 -Wall -Wextra -Werror -fsanitize=fuzzer "$@" "${rti[@]}" -DPREFIX="$prefix" \
        -DHEADER="\"$prefix.h\"" -include "$work/nominal.h" -include "$work/bound.h" -I"$dir" -I"$root/tests/c" \
        "$root/tests/c/fuzz_harness.c" "${objs[@]}" -lm -o "$out"
}
build_fuzzer "$work/fuzz" "${san[@]}"

export UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
if [ "$seconds" = replay ]; then
    # every committed corpus input once (no mutation): the harness builds and its invariants hold on them
    echo "fuzz.sh: replaying tests/c/fuzz_corpus on $prefix ($mode)" >&2
    set +e
    "$work/fuzz" -runs=0 -timeout=120 -rss_limit_mb=2048 -artifact_prefix="$work/artifacts/" \
        "$root/tests/c/fuzz_corpus" >"$work/fuzz.log" 2>&1
    rc=$?
    set -e
    n=$(find "$root/tests/c/fuzz_corpus" -type f | wc -l)
    if [ "$rc" -ne 0 ]; then
        grep -E 'INVARIANT|ERROR: |runtime error|SUMMARY' "$work/fuzz.log" | head -20 >&2 || true
        echo "fuzz.sh: FINDING replaying the corpus (exit code $rc); the log is $work/fuzz.log" >&2
        exit 1
    fi
    echo "replayed: $n inputs of tests/c/fuzz_corpus, $(grep -E '^#[0-9]+' "$work/fuzz.log" | tail -1)"
    echo "spec $spec, backend $backend ($variant), mode $mode; solve bound: ${bound:+$bound (QPs per solve, iterations per QP) from }$bound_from"
    echo "fuzz.sh: no finding"
    exit 0
fi

echo "fuzz.sh: fuzzing $prefix ($mode) for $seconds s, $jobs job(s)" >&2
set +e
rm -f "$work/slowest.txt"
PACGEN_FUZZ_STATS="$work/slowest.txt" \
    "$work/fuzz" -fork="$jobs" -ignore_crashes=0 -max_total_time="$seconds" -timeout=120 -rss_limit_mb=2048 \
    -entropic_scale_per_exec_time=1 \
    -print_final_stats=1 -artifact_prefix="$work/artifacts/" "$work/corpus" "$root/tests/c/fuzz_corpus" \
    >"$work/fuzz.log" 2>&1
rc=$?
set -e
# fork mode: "#<execs>: cov: <edges> ft: <features> corp: ... exec/s: ... oom/timeout/crash: a/b/c ..."
last=$(grep -E '^#[0-9]+: cov:' "$work/fuzz.log" | tail -1 || true)
execs=$(echo "$last" | sed -nE 's/^#([0-9]+):.*/\1/p')
cov=$(echo "$last" | sed -nE 's/.* cov: ([0-9]+).*/\1/p')
ft=$(echo "$last" | sed -nE 's/.* ft: ([0-9]+).*/\1/p')
# (exec/s there is the last job's; the rate reported is executions / time over the whole run)
elapsed=$(echo "$last" | sed -nE 's/.* time: ([0-9]+)s.*/\1/p')
rate=$(awk -v n="${execs:-0}" -v t="${elapsed:-0}" 'BEGIN {if (t > 0) printf "%.1f", n / t; else print 0}')
failures=$(echo "$last" | sed -nE 's/.* oom\/timeout\/crash: ([0-9]+\/[0-9]+\/[0-9]+).*/\1/p')
# each fuzzing process appends "<units> <wall s> <cpu s> <median cpu s>" to PACGEN_FUZZ_STATS at exit: its
# slowest solve and the median CPU time of a solve of the nominal closed loop, measured at its start
slow=$(sort -k1,1n "$work/slowest.txt" 2>/dev/null | tail -1 | cut -d' ' -f1-3 || true)
slow_s=$(sort -k3,3g "$work/slowest.txt" 2>/dev/null | tail -1 | cut -d' ' -f1-3 || true)
median=$(sort -k4,4g "$work/slowest.txt" 2>/dev/null | awk '{m[NR] = $4} END {if (NR) print m[int((NR + 1) / 2)]}' || true)
ratio=$(echo "${slow_s:-0 0 0}" | awk -v m="${median:-0}" '{if (m > 0) printf "%.0f", $3 / m; else print "?"}')
# libFuzzer also keeps inputs slower than 10 s of wall time (slow-unit-*): not findings, since the
# budget invariant is counted, and a loaded machine stretches wall time; reported apart
slow_units=$(find "$work/artifacts" -type f -name 'slow-unit-*' | wc -l)
findings=$(find "$work/artifacts" -type f ! -name 'slow-unit-*' | wc -l)
most_qps=$(sort -k5,5n "$work/slowest.txt" 2>/dev/null | tail -1 | cut -d' ' -f5 || true)
echo "spec $spec, backend $backend ($variant), mode $mode, $seconds s"
echo "solve bound: ${bound:+$bound (QPs per solve, iterations per QP) from }$bound_from; most QPs in one solve: ${most_qps:-none}"
echo "executions: ${execs:-0}  exec/s: ${rate:-0}  coverage: ${cov:-0} edges, ${ft:-0} features  corpus: $(find "$work/corpus" -type f | wc -l) inputs"
echo "oom/timeout/crash: ${failures:-0/0/0}  findings: $findings (in $work/artifacts)  inputs > 10 s wall: $slow_units"
echo "most budget used by one solve (units wall-s cpu-s): ${slow:-none} (budget ${budget_units})"
echo "longest solve in CPU time (units wall-s cpu-s): ${slow_s:-none}"
echo "nominal median solve (CPU s, closed loop at start-up): ${median:-none}  longest / median: ${ratio}"
# source coverage of the corpus (llvm-cov, when installed): the corpus replayed by a build with clang's
# source-based coverage, reported for pacgen's glue and for everything
cov_tool=
[ "${PACGEN_FUZZ_COVERAGE:-1}" = 0 ] || cov_tool=$(command -v llvm-cov || ls /usr/lib/llvm-*/bin/llvm-cov 2>/dev/null | tail -1 || true)
prof_tool=$(command -v llvm-profdata || ls /usr/lib/llvm-*/bin/llvm-profdata 2>/dev/null | tail -1 || true)
if [ "${PACGEN_FUZZ_COVERAGE:-1}" = 0 ]; then
    echo "source coverage: not measured (PACGEN_FUZZ_COVERAGE=0)"
elif [ -n "$cov_tool" ] && [ -n "$prof_tool" ]; then
    build_fuzzer "$work/fuzz-cov" -O0 -fprofile-instr-generate -fcoverage-mapping -fsanitize=fuzzer-no-link
    rm -rf "$work/profraw"; mkdir -p "$work/cov-artifacts"
    LLVM_PROFILE_FILE="$work/profraw/%p.profraw" "$work/fuzz-cov" -runs=0 -timeout=120 \
        -artifact_prefix="$work/cov-artifacts/" "$work/corpus" \
        "$root/tests/c/fuzz_corpus" >"$work/cov.log" 2>&1 || true
    "$prof_tool" merge -sparse "$work"/profraw/*.profraw -o "$work/cov.profdata"
    "$cov_tool" report "$work/fuzz-cov" -instr-profile="$work/cov.profdata" >"$work/coverage.txt" 2>&1 || true
    awk -v g="$prefix.c" '$1 ~ g"$" || $1 == "TOTAL" {print "source coverage " ($1 == "TOTAL" ? "(all)" : "(glue " g ")") \
        ": regions " $4 ", functions " $7 ", lines " $10}' "$work/coverage.txt"
else
    echo "source coverage: llvm-cov and llvm-profdata not found (Debian: apt-get install -y llvm)"
fi
if [ "$rc" -ne 0 ] || [ "$findings" -ne 0 ] || { [ -n "$failures" ] && [ "$failures" != "0/0/0" ]; }; then
    grep -E 'INVARIANT|ERROR: |runtime error|SUMMARY' "$work/fuzz.log" "$work"/fuzz-*.log 2>/dev/null | head -20 >&2 || true
    echo "fuzz.sh: FINDING (exit code $rc); the log is $work/fuzz.log" >&2
    exit 1
fi
echo "fuzz.sh: no finding"
