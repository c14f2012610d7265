#!/bin/bash
# Flight recorder end to end with the demo model: lewam-run --record then lewam-replay (all bit-identical); a run
# killed with SIGKILL mid-rollout leaves only complete records (replay refuses the unfinished recording, and with
# --partial every record replays, no temporary file counts); replay refuses another weight file, a truncated record,
# a deleted record, a recording mixed with another and a missing manifest.
# usage: test_recorder_cli.sh LEWAM_RUN LEWAM_REPLAY DEMO_LWM LEWAM_EXPORT WORKDIR
set -u
run=$1 replay=$2 demo=$3 export=$4 work=$5
fail() { echo "FAIL: $*"; exit 1; }
rm -rf "$work"; mkdir -p "$work"
common=(--weights "$demo" --robot fake --rt-priority 0 --no-mlock --threads 2 --quiet)

# 1. A 10 s recorded demo rollout replays bit-identical.
"$run" "${common[@]}" --duration 10 --record "$work/rec" > "$work/run.txt" 2>&1 || { cat "$work/run.txt"; fail "lewam-run --record"; }
cat "$work/run.txt"
grep -q "recorder: [0-9]* written, 0 dropped" "$work/run.txt" || fail "no recorder summary line without drops"
n=$(ls "$work/rec" | grep -c '^req-[0-9]*\.lwr$')
[ "$n" -ge 3 ] || fail "only $n records"
[ -s "$work/rec/manifest.json" ] || fail "no manifest"
[ -s "$work/rec/ticks.csv" ] || fail "no ticks.csv in the recording"
"$replay" "$work/rec" > "$work/replay.txt" 2>&1; rc=$?
cat "$work/replay.txt"
[ $rc -eq 0 ] || fail "replay exit $rc"
grep -q "^$n of $n chunks bit-identical" "$work/replay.txt" || fail "not all $n chunks bit-identical"

# 2. SIGKILL mid-rollout: what is left replays; temporary names are not records.
"$run" "${common[@]}" --duration 30 --record "$work/killed" > "$work/killed.txt" 2>&1 &
pid=$!
for _ in $(seq 1 300); do
  k=$(ls "$work/killed" 2>/dev/null | grep -c '^req-[0-9]*\.lwr$')
  [ "$k" -ge 4 ] && break
  sleep 0.1
done
kill -9 $pid; wait $pid 2>/dev/null
k=$(ls "$work/killed" | grep -c '^req-[0-9]*\.lwr$')
[ "$k" -ge 4 ] || fail "only $k records before the kill"
echo partial > "$work/killed/.req-999999.lwr.tmp"  # what a kill inside a write leaves
"$replay" "$work/killed" > "$work/killed_refused.txt" 2>&1; rc=$?
cat "$work/killed_refused.txt"
[ $rc -eq 2 ] && grep -q "did not finish" "$work/killed_refused.txt" || fail "unfinished recording not refused"
"$replay" "$work/killed" --partial > "$work/killed_replay.txt" 2>&1; rc=$?
cat "$work/killed_replay.txt"
[ $rc -eq 0 ] || fail "replay --partial of the killed recording: exit $rc"
k2=$(ls "$work/killed" | grep -c '^req-[0-9]*\.lwr$')
grep -q "^$k2 of $k2 chunks bit-identical" "$work/killed_replay.txt" || fail "killed recording: not all bit-identical"

# 3. Refusals.
"$export" --synthetic tiny --seed 7 -o "$work/other.lwm" > /dev/null || fail "export other weights"
"$replay" "$work/rec" --weights "$work/other.lwm" > "$work/r1.txt" 2>&1; rc=$?
cat "$work/r1.txt"
[ $rc -eq 2 ] && grep -q "is not the weight file of this recording" "$work/r1.txt" || fail "other weights not refused"
cp -r "$work/rec" "$work/trunc"
f=$(ls "$work/trunc"/req-*.lwr | head -1)
truncate -s -100 "$f"
"$replay" "$work/trunc" > "$work/r2.txt" 2>&1; rc=$?
cat "$work/r2.txt"
[ $rc -eq 2 ] && grep -q "truncated" "$work/r2.txt" || fail "truncated record not refused"
cp -r "$work/rec" "$work/gap"
del=$(basename "$(ls "$work/gap"/req-*.lwr | sed -n 2p)")
rm "$work/gap/$del"
"$replay" "$work/gap" > "$work/r4.txt" 2>&1; rc=$?
cat "$work/r4.txt"
[ $rc -eq 2 ] && grep -q "1 record(s) missing" "$work/r4.txt" || fail "deleted record not refused"
[ -f "$work/killed/$del" ] || fail "the killed recording has no $del"
cp "$work/killed/$del" "$work/gap/$del"  # the same request of another run
"$replay" "$work/gap" --partial > "$work/r5.txt" 2>&1; rc=$?
cat "$work/r5.txt"
[ $rc -eq 2 ] && grep -q "from another recording" "$work/r5.txt" || fail "foreign record not refused"
grep -q '"backend": "cpu"' "$work/rec/manifest.json" || fail "manifest backend"
# --backend gles is a backend of this build (whether this machine's EGL runs it is another matter).
timeout -k 5 120 "$replay" "$work/rec" --backend=gles > "$work/r6.txt" 2>&1; rc=$?
cat "$work/r6.txt"
[ $rc -ne 64 ] && [ $rc -ne 124 ] && ! grep -q "only cpu" "$work/r6.txt" || fail "--backend gles refused: exit $rc"
grep -q '"records": '"$n" "$work/rec/manifest.json" || fail "manifest record count"
rm "$work/trunc/manifest.json"
"$replay" "$work/trunc" > "$work/r3.txt" 2>&1; rc=$?
cat "$work/r3.txt"
[ $rc -eq 2 ] && grep -q "manifest.json: missing" "$work/r3.txt" || fail "missing manifest not refused"
"$replay" "$work/rec" --threads abc > /dev/null 2>&1; [ $? -eq 64 ] || fail "bad --threads accepted"
echo PASS
rm -rf "$work"
