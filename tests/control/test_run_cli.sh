#!/bin/bash
# lewam-run / lewam-replay / lewam-infer refusals that must be clear errors, never a hang, a crash or a silent
# default: GNU --opt=value, an option given twice, a stray positional, an empty value, a hex float; random weights
# on real arms; a FIFO where telemetry, the safety config or a record would be read or written; a --record folder
# that is not empty; a weight path JSON cannot hold; a safety config with a duplicate key or nested 100000 deep;
# world-model monitor flags that cannot work (an unknown mode, a threshold for a monitor that is off, log/hold/stop
# with a policy without the head) and calibrations that cannot (no --alpha, no comparable score in a recording).
# Every command runs under `timeout`: exit 124 means it hung.
# usage: test_run_cli.sh LEWAM_RUN LEWAM_REPLAY LEWAM_INFER DEMO_LWM WORKDIR
set -u
run=$1 replay=$2 infer=$3 demo=$4 work=$5
fail() { echo "FAIL: $*"; exit 1; }
rm -rf "$work"; mkdir -p "$work"
common=(--weights "$demo" --robot fake --rt-priority 0 --no-mlock --threads 2 --quiet)

# expect RC PATTERN CMD...: the command exits RC within 30 s and its stderr matches PATTERN.
expect() {
  local want=$1 pattern=$2; shift 2
  timeout -k 5 30 "$@" > "$work/out.txt" 2> "$work/err.txt"; local rc=$?
  [ $rc -ne 124 ] || fail "hung: $*"
  [ $rc -eq "$want" ] || { cat "$work/err.txt"; fail "exit $rc (expected $want): $*"; }
  grep -q -- "$pattern" "$work/err.txt" || { cat "$work/err.txt"; fail "no '$pattern' from: $*"; }
}

# Command lines.
expect 2 "given twice" "$run" --duration 1 --duration 2
expect 2 "unexpected argument 'extra'" "$run" extra
expect 2 "--weights: empty value" "$run" --weights ''
expect 2 "--safety: empty value" "$run" --safety=
expect 2 "--record: empty value" "$run" --record ''
expect 2 "--duration: expected a number in \[0, 3600\], got '0x1p1'" "$run" --duration 0x1p1
expect 2 "--quiet takes no value" "$run" --quiet=1
expect 64 "--threads: expected an integer in \[1, 256\], got '0'" "$replay" "$work" --threads=0
expect 2 "given twice" "$infer" --task 0 --task 1
expect 2 "unexpected argument 'extra'" "$infer" extra
expect 2 "--guide-max-weight: expected a number" "$infer" --guide-max-weight 0x10
# GNU --opt=value is taken (a short run: it must reach the summary; 3 = a watchdog stopped it on a loaded machine,
# still a rollout that parsed its arguments).
timeout -k 5 60 "$run" "${common[@]:2}" --weights="$demo" --duration=1 > "$work/gnu.txt" 2>&1; rc=$?
[ $rc -eq 0 ] || [ $rc -eq 3 ] || { cat "$work/gnu.txt"; fail "--opt=value run: exit $rc"; }
grep -q "duration            .* s, stop: " "$work/gnu.txt" || { cat "$work/gnu.txt"; fail "--opt=value: no summary"; }

# Random weights never drive real arms by default (refused before any CAN interface is touched).
expect 1 "no weight file named" env -u LEWAM_WEIGHTS "$run" --robot can
expect 1 "holds synthetic (random) weights" "$run" --robot can --weights "$demo"

# FIFOs: telemetry's files, the safety config.
mkdir -p "$work/tel" && mkfifo "$work/tel/ticks.csv"
expect 1 "ticks.csv is a FIFO" "$run" "${common[@]}" --duration 2 --telemetry "$work/tel"
mkdir -p "$work/recfifo" && mkfifo "$work/recfifo/ticks.csv"
expect 1 "ticks.csv is a FIFO" "$run" "${common[@]}" --duration 2 --record "$work/recfifo"
expect 1 "ticks.csv is a FIFO" "$run" "${common[@]}" --duration 2 --record "$work/recfifo" --record-overwrite
mkfifo "$work/safety.json"
expect 1 "is a FIFO, expected a regular file" "$run" "${common[@]}" --duration 2 --safety "$work/safety.json"

# Safety configs that are ambiguous or hostile.
echo '{"clearance": 0.5, "clearance": 0.0}' > "$work/dup.json"
expect 1 'duplicate key "clearance"' "$run" "${common[@]}" --duration 2 --safety "$work/dup.json"
/usr/bin/python3 -c "print('[' * 100000 + ']' * 100000)" > "$work/deep.json"
expect 1 "nested deeper than 64 levels" "$run" "${common[@]}" --duration 2 --safety "$work/deep.json"
/usr/bin/python3 -c "print('{\"clearance\": \"' + 'x' * 1000000 + '\"}')" > "$work/long.json"
expect 1 "a string of 1000000 bytes" "$run" "${common[@]}" --duration 2 --safety "$work/long.json"
[ "$(wc -c < "$work/err.txt")" -lt 1000 ] || fail "the error echoes the whole value"

# --record: a folder in use, a path JSON cannot hold.
mkdir -p "$work/used" && echo old > "$work/used/req-000001.lwr"
expect 1 "is not empty" "$run" "${common[@]}" --duration 2 --record "$work/used"
cp "$demo" "$work/w$(printf '\xff').lwm"
expect 1 "not valid UTF-8" "$run" --weights "$work/w$(printf '\xff').lwm" --robot fake --rt-priority 0 --no-mlock --threads 2 --quiet --duration 2 --record "$work/utf8"

# World-model monitor.
expect 2 "--monitor: expected off, log, hold or stop, got 'maybe'" "$run" --monitor maybe
expect 2 "--monitor-threshold: the monitor is off" "$run" --monitor off --monitor-threshold 0.1
expect 2 "--monitor-every: expected an integer" "$run" --monitor-every 0
expect 2 "--monitor-candidates: expected an integer" "$run" --monitor-candidates 6
expect 1 "has no world-model head" "$run" "${common[@]}" --policy bringup --duration 1 --monitor log
expect 1 "has no world-model head" "$run" "${common[@]}" --policy bringup --duration 1 --monitor stop --monitor-threshold 0.5
expect 1 "the monitor is off" "$run" "${common[@]}" --policy bringup --duration 1 --monitor-threshold 0.5
expect 64 "--calibrate: needs --alpha A" "$replay" --calibrate "$work"
expect 64 "--calibrate: needs --out FILE" "$replay" --calibrate "$work" --alpha 0.5
expect 64 "--alpha / --out: only with --calibrate" "$replay" "$work" --alpha 0.5
expect 64 "--alpha: expected a number" "$replay" --calibrate "$work" --alpha 1.5 --out "$work/t.json"
expect 2 "manifest.json: missing" "$replay" --calibrate "$work/nothing" --alpha 0.5 --out "$work/t.json"
if ! timeout -k 5 60 "$run" "${common[@]}" --duration 1.5 --monitor off --record "$work/nomon" > "$work/nomon.txt" 2>&1; then
  grep -q "duration            .* s, stop: " "$work/nomon.txt" || { cat "$work/nomon.txt"; fail "--record --monitor off: no summary"; }
fi
expect 2 "no comparable world-model score" "$replay" --calibrate "$work/nomon" --alpha 0.5 --out "$work/t.json"
[ ! -e "$work/t.json" ] || fail "a refused calibration wrote a threshold file"
echo PASS
rm -rf "$work"
