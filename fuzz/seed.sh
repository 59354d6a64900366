#!/bin/sh
# Builds the seed corpora of the `cargo fuzz` targets, fuzz/corpus/<target>/
# (untracked): the library's seeds (`cargo run --example fuzz_seeds`: the
# same small valid files the bounded fuzz run mutates, from tests/fixtures
# and the library's writers), then files of a tiny synthetic dataset
# (`scaredc synth`), then, if SAMPLES names a folder of real SCARED files
# (e.g. ../shared/samples/scared), those. Files above SEED_MAX_BYTES (256 KB
# by default) are left out: libFuzzer's speed is its inputs' size.
#
#   fuzz/seed.sh                      # from anywhere; SCAREDC=path/to/scaredc to reuse a binary
#   SAMPLES=../shared/samples/scared SEED_MAX_BYTES=3000000 fuzz/seed.sh
set -eu
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
corpus=fuzz/corpus
max=${SEED_MAX_BYTES:-262144}

cargo run -q --example fuzz_seeds -- "$corpus"

scaredc=${SCAREDC:-}
if [ -z "$scaredc" ]; then
    cargo build -q --bin scaredc
    scaredc=target/debug/scaredc
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$scaredc" synth --out "$tmp/synth" --datasets 1 --keyframes 1 --frames 2 --scale 0.125 >/dev/null
seq=$tmp/synth/dataset/dataset_1/keyframe_1
mkdir -p "$tmp/x"
tar xzf "$seq/data/frame_data.tar.gz" -C "$tmp/x"
tar xzf "$seq/data/scene_points.tar.gz" -C "$tmp/x"

# add TARGET FILE [NAME]: FILE as a seed of TARGET, unless it is too big.
add() {
    [ -f "$2" ] || return 0
    size=$(wc -c <"$2")
    if [ "$size" -gt "$max" ]; then
        echo "skipped $2 ($size bytes > SEED_MAX_BYTES=$max)"
        return 0
    fi
    mkdir -p "$corpus/$1"
    cp "$2" "$corpus/$1/${3:-$(basename "$2")}"
}

add opencv_yaml "$seq/endoscope_calibration.yaml" synth-calibration.yaml
add frame_data_tar_gz "$seq/data/frame_data.tar.gz" synth.tar.gz
add scene_points_tar_gz "$seq/data/scene_points.tar.gz" synth.tar.gz
add keyframe_depth_tiff "$seq/left_depth_map.tiff" synth-left.tiff
add keyframe_depth_tiff "$seq/right_depth_map.tiff" synth-right.tiff
add png "$seq/Left_Image.png" synth-left.png
add depth_exr "$seq/ground_truth/depth/keyframe.exr" synth-keyframe.exr
for f in $(find "$tmp/x" -name 'frame_data*.json'); do add frame_data_json "$f" "synth-$(basename "$f")"; done
for f in $(find "$tmp/x" -name 'scene_points*.tiff'); do add scene_points_tiff "$f" "synth-$(basename "$f")"; done

# Files of tests/fixtures beyond the library's seeds (the real SCARED images).
for f in tests/fixtures/scared/*.png; do add png "$f" "fixture-$(basename "$f")"; done

if [ -n "${SAMPLES:-}" ]; then
    for f in "$SAMPLES"/*.json; do add frame_data_json "$f" "sample-$(basename "$f")"; done
    for f in "$SAMPLES"/*.png; do add png "$f" "sample-$(basename "$f")"; done
    for f in "$SAMPLES"/*.yaml; do add opencv_yaml "$f" "sample-$(basename "$f")"; done
    for f in "$SAMPLES"/*.tiff; do add keyframe_depth_tiff "$f" "sample-$(basename "$f")"; done
fi
for d in "$corpus"/*/; do
    printf '%-24s %s files\n' "$(basename "$d")" "$(ls "$d" | wc -l)"
done
