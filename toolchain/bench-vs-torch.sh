#!/usr/bin/env bash
# lewam-bench (CPU backend) and the PyTorch eager baseline (tests/reference/torch_baseline.py) side by side, in one
# invocation, on the full-size synthetic bf16 model; prints one table: per stage the median ms of each and
# torch / lewam, the chunk ratio, the machine (CPU model, cores) and the 1-minute load average before and after.
# A benchmark: it exits non-zero only when something fails to run (1) or on a usage error (2), never on a ratio.
#
# Usage: toolchain/bench-vs-torch.sh [--build DIR] [--weights FILE] [--threads N] [--iterations N] [--rounds N]
#                                    [--tiny] [--int8] [-- TORCH_BASELINE_ARGS...]
#   --build DIR     directory with lewam-export and lewam-bench (a build tree's bin/ or the tree itself;
#                   default build/release/bin)
#   --weights FILE  reuse this .lwm; without it the script exports `lewam-export --synthetic full --seed 1
#                   --dtype bf16` into a temporary directory (about 2 GB; removed at exit)
#   --threads N     both programs (default 2); --iterations N timed chunks of each (default 5)
#   --rounds N      run the pair N times, alternating lewam-bench and torch (default 1: back to back); the table
#                   then gives the median over the rounds of each run's median
#   --tiny          the tiny synthetic model on both sides (checks the script in seconds; its ratio means nothing)
#   --int8          lewam-bench on the int8 export (--dtype int8), and PyTorch both ways in each round: its bf16
#                   autocast and its own dynamic int8 (--precision int8); two tables, lewam int8 against each
#   -- ARGS         passed on to torch_baseline.py, e.g. -- --work runtime or -- --precision bf16
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py=/usr/bin/python3   # Debian's interpreter (python3-torch); the python3 on PATH may be another one
baseline="$root/tests/reference/torch_baseline.py"

usage() { sed -n '7,19p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit 2; }
show_help() { sed -n '7,19p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0; }
die() { echo "bench-vs-torch: $*" >&2; exit 1; }
positive() {  # NAME VALUE
  [[ "$2" =~ ^[1-9][0-9]{0,5}$ ]] || { echo "bench-vs-torch: $1 expects a positive integer, got '$2'" >&2; exit 2; }
}

build="build/release/bin"; weights=""; threads=2; iterations=5; rounds=1; kind=full; dtype=bf16
torch_args=()
while (($#)); do
  case "$1" in
    --build|--weights|--threads|--iterations|--rounds)
      (($# >= 2)) || { echo "bench-vs-torch: $1 needs a value" >&2; usage; }
      case "$1" in
        --build) build="$2" ;;
        --weights) weights="$2" ;;
        --threads) positive "$1" "$2"; threads="$2" ;;
        --iterations) positive "$1" "$2"; iterations="$2" ;;
        --rounds) positive "$1" "$2"; rounds="$2" ;;
      esac
      shift 2 ;;
    --tiny) kind=tiny; shift ;;
    --int8) dtype=int8; shift ;;
    --) shift; torch_args=("$@"); break ;;
    -h|--help) show_help ;;
    *) echo "bench-vs-torch: unknown option '$1'" >&2; usage ;;
  esac
done

[[ -x "$py" ]] || die "$py not found (toolchain/install-deps.sh installs python3-torch for it)"
[[ -f "$baseline" ]] || die "$baseline not found"
[[ "$build" = /* ]] || build="$root/$build"
if [[ ! -x "$build/lewam-bench" && -x "$build/bin/lewam-bench" ]]; then build="$build/bin"; fi
[[ -x "$build/lewam-bench" ]] || die "no lewam-bench in $build (build it: cmake --build <dir> --target lewam-bench lewam-export)"

tmp="$(mktemp -d "${TMPDIR:-/tmp}/bench-vs-torch.XXXXXX")"
trap 'rm -rf "$tmp"' EXIT

if [[ -n "$weights" ]]; then
  [[ -f "$weights" ]] || die "--weights $weights: no such file"
else
  [[ -x "$build/lewam-export" ]] || die "no lewam-export in $build (needed without --weights)"
  weights="$tmp/$kind-$dtype.lwm"
  echo "bench-vs-torch: exporting the synthetic $kind $dtype model to $weights"
  "$build/lewam-export" --synthetic "$kind" --seed 1 --dtype "$dtype" -o "$weights" >"$tmp/export.log" 2>&1 ||
    { cat "$tmp/export.log" >&2; die "lewam-export failed"; }
fi
tiny_flag=()
[[ "$kind" == tiny ]] && tiny_flag=(--tiny)

cpu="$(grep -m1 '^model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')"
cores="$(nproc)"
load_before="$(cut -d' ' -f1 /proc/loadavg)"
echo "machine: ${cpu:-unknown CPU}, $cores cores (nproc); 1-min load average before: $load_before"

compare=(); compare_int8=()
for ((r = 1; r <= rounds; r++)); do
  lj="$tmp/lewam.$r.json"; tj="$tmp/torch.$r.json"
  echo "bench-vs-torch: round $r of $rounds: lewam-bench"
  "$build/lewam-bench" --weights "$weights" --json --iterations "$iterations" --threads "$threads" \
    --backend cpu >"$lj" 2>"$tmp/lewam.$r.err" || { cat "$tmp/lewam.$r.err" >&2; die "lewam-bench failed"; }
  echo "bench-vs-torch: round $r of $rounds: torch_baseline.py"
  "$py" "$baseline" --json --iterations "$iterations" --threads "$threads" "${tiny_flag[@]}" "${torch_args[@]}" \
    >"$tj" 2>"$tmp/torch.$r.err" || { cat "$tmp/torch.$r.err" >&2; die "torch_baseline.py failed"; }
  compare+=(--compare "$lj" "$tj")
  if [[ "$dtype" == int8 ]]; then
    tq="$tmp/torch-int8.$r.json"
    echo "bench-vs-torch: round $r of $rounds: torch_baseline.py --precision int8"
    "$py" "$baseline" --json --iterations "$iterations" --threads "$threads" "${tiny_flag[@]}" --precision int8 \
      --work runtime "${torch_args[@]}" >"$tq" 2>"$tmp/torch-int8.$r.err" ||
      { cat "$tmp/torch-int8.$r.err" >&2; die "torch_baseline.py --precision int8 failed"; }
    compare_int8+=(--compare "$lj" "$tq")
  fi
done

load_after="$(cut -d' ' -f1 /proc/loadavg)"
echo
echo "machine: ${cpu:-unknown CPU}, $cores cores; 1-min load average before $load_before, after $load_after"
"$py" "$baseline" "${compare[@]}" || die "cannot build the table"
if [[ "$dtype" == int8 ]]; then
  echo
  echo "lewam int8 against PyTorch's own dynamic int8:"
  "$py" "$baseline" "${compare_int8[@]}" || die "cannot build the int8 table"
fi
