#!/bin/sh
# Seeds the fuzz corpora (fuzz/corpus/<target>/, git-ignored) from the authors' reference files
# and from `fishloc simulate` output. The reference files are copied at run time, never committed.
# Usage: fuzz/seed.sh   (from anywhere; FISHLOC_REFERENCE_DIR overrides ../shared/reference)
set -eu
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
reference=${FISHLOC_REFERENCE_DIR:-$root/../shared/reference}
corpus=$here/corpus
mkdir -p "$corpus/wav_locate" "$corpus/config" "$corpus/samples_locate" "$corpus/solver" "$corpus/command" \
    "$corpus/dataset" "$corpus/depth_decode" "$corpus/results_log" "$corpus/results_track" \
    "$corpus/replay_start_time" "$corpus/burst" "$corpus/pulse_calibration"

if [ -f "$reference/10ms_chirp_seq.wav" ]; then
    cp -f "$reference"/*.wav "$corpus/wav_locate/"
else
    echo "seed.sh: no reference files in $reference; seeding from the simulator only" >&2
fi

cargo build --quiet --manifest-path "$root/Cargo.toml" --bin fishloc
fishloc=$root/target/debug/fishloc
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# A short window (pre-roll 0, 0.84 s) keeps the simulated seeds small; the command chirp moves
# up to the end of the sequence (0.81 s) so that it still ends inside the window.
sed -e 's/^window_s = 2.5/window_s = 0.84/' -e 's/^pre_roll_s = 0.5/pre_roll_s = 0.0/' \
    -e 's/^at_s = 1.2/at_s = 0.81/' "$root/config/fishloc.toml" >"$tmp/short.toml"
for format in s16 f32 s32-stereo; do
    "$fishloc" simulate --config "$tmp/short.toml" --position 0.77,-0.77,1.87 --format "$format" \
        --output "$corpus/wav_locate/sim-short-$format.wav"
done
"$fishloc" simulate --position=-1.0,1.2,0.8 --snr-db 10 --seed 3 --format s16 \
    --output "$corpus/wav_locate/sim-full-s16.wav"
"$fishloc" simulate --position 0.5,0.5,1.0 --silent 0 --format s16 \
    --output "$corpus/wav_locate/sim-silent0-s16.wav"

cp "$root/config/fishloc.toml" "$corpus/config/default.toml"
cp "$tmp/short.toml" "$corpus/config/short-window.toml"
sed -e 's/^shape = "cylinder"/shape = "box"/' -e 's/^radius_m = 3.65/size_m = [8.0, 8.0, 3.0]/' \
    -e '/^depth_m = 2.7/d' "$root/config/fishloc.toml" >"$corpus/config/box.toml"
sed -e 's/^backend = "none"/backend = "sim"/' -e 's/^# surface_pressure_pa = /surface_pressure_pa = /' \
    -e 's/^water = "fresh"/water = 1025.5/' "$root/config/fishloc.toml" >"$corpus/config/depth-sim.toml"

# dataset: eval-dev's truth, index and geometry files when they are there (FISHLOC_EVAL_DEV_DIR).
eval_dev=${FISHLOC_EVAL_DEV_DIR:-$root/../shared/eval-dev}
if [ -f "$eval_dev/truth.jsonl" ]; then
    head -n 20 "$eval_dev/truth.jsonl" >"$corpus/dataset/truth.jsonl"
    head -n 20 "$eval_dev/index.jsonl" >"$corpus/dataset/index.jsonl"
    cp -f "$eval_dev"/geometry_*.json "$corpus/dataset/"
else
    echo "seed.sh: no eval-dev files in $eval_dev; the dataset corpus starts empty" >&2
fi

# pulse_calibration: a calibration of four simulated recordings, and their positions file.
: >"$corpus/pulse_calibration/positions.txt"
for p in 1.0,0.5,1.0 -1.5,1.0,1.8 0.3,-2.0,0.6 2.0,1.5,2.0; do
    "$fishloc" simulate --position "$p" --effects speaker --rig-seed 7 -o "$tmp/cal_$p.wav" >/dev/null
    echo "cal_$p.wav $(echo "$p" | tr , ' ')" >>"$corpus/pulse_calibration/positions.txt"
done
"$fishloc" calibrate --positions "$corpus/pulse_calibration/positions.txt" \
    -o "$corpus/pulse_calibration/rig.toml" "$tmp"/cal_*.wav 2>/dev/null

# results_log: the results log of a short simulated run.
"$fishloc" run --sim --cycles 2 --results "$corpus/results_log/run.jsonl" >/dev/null
# results_track: the same kind of log, its first byte the harness's mode (0: the text as it is).
{ printf '\000'; cat "$corpus/results_log/run.jsonl"; } >"$corpus/results_track/run.jsonl"

# replay_start_time: a sidecar and the file names a replay reads times from.
printf '{"start_utc": "2026-12-18T01:30:00.000Z"}' >"$corpus/replay_start_time/sidecar.json"
printf 'rec-20261218T013000.250Z.wav' >"$corpus/replay_start_time/basic-name"
printf '2026-12-18T03:30:00+02:00.wav' >"$corpus/replay_start_time/rfc3339-name"

# samples_locate, solver, command, burst and depth_decode take structured input (the arbitrary crate): a few random seeds.
for i in 1 2 3 4; do
    head -c 256 /dev/urandom >"$corpus/samples_locate/random-$i"
    head -c 256 /dev/urandom >"$corpus/solver/random-$i"
    head -c 256 /dev/urandom >"$corpus/command/random-$i"
    head -c 256 /dev/urandom >"$corpus/burst/random-$i"
    head -c 26 /dev/urandom >"$corpus/depth_decode/random-$i"
done
echo "seed.sh: corpora in $corpus"
