#!/usr/bin/env bash
# Builds here what benchmarks/device.sh needs on a borrowed GPU machine, which has no network, no
# Rust toolchain and another Python (3.12 with numpy, scipy, pytest, pillow, tqdm): one folder,
# under the 64 MiB a device call may carry.
#
#   bash benchmarks/device_prepare.sh [KIT]        # default .device_kit (git-ignored)
#
# It holds: gs2m's abi3 wheel (any CPython >= 3.9) and the pure-Python trimesh; the cargo test
# binaries (each kernel against its f64 oracle), stripped and xz-compressed; the Vulkan loader's
# .deb (the GPU images carry the driver's ICD, not always libvulkan1); and the PNG views and
# poses of shiny_courtyard_256. The DTU-size scene is generated on the device (device_bench.py).
# Needs what scripts/test.sh installs (.venv with maturin) and ../shared/scenes.
set -euo pipefail
cd "$(dirname "$0")/.."
kit=${1:-.device_kit}
scene=../shared/scenes/shiny_courtyard_256
[ -x .venv/bin/python ] || { echo "run scripts/test.sh first (it makes .venv with maturin)" >&2; exit 2; }
[ -d "$scene" ] || { echo "no $scene: the development scenes are needed for the training bench" >&2; exit 2; }
rm -rf "$kit" && mkdir -p "$kit/wheels" "$kit/tests" "$kit/debs"

echo "== the gs2m wheel"
.venv/bin/python -m maturin build --release --quiet --out "$kit/wheels"
trimesh=$(.venv/bin/python -c 'import trimesh; print(trimesh.__version__)')
.venv/bin/python -m pip download -q --no-deps --only-binary=:all: -d "$kit/wheels" "trimesh==$trimesh"

echo "== the cargo test binaries"
cargo test --release -p gs2m-core --no-run --message-format=json 2>/dev/null | .venv/bin/python -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["kind"] == ["test"]:
        print(m["target"]["name"], m["executable"])
' | while read -r name exe; do
    strip -o "$kit/tests/$name" "$exe"
    xz -9 -T0 "$kit/tests/$name"
done

echo "== the Vulkan loader"
(cd "$kit/debs" && apt-get download -qq libvulkan1) || echo "   apt-get download libvulkan1 failed: device.sh then needs a loader on the machine"

echo "== the development scene (its PNG views and poses; GS2M_SCENES finds it for pytest)"
dst="$kit/scenes/$(basename "$scene")"
for split in train test; do
    mkdir -p "$dst/$split"
    cp "$scene/transforms_$split.json" "$dst/"
    cp "$scene/$split"/*.png "$dst/$split/"
done
cp "$scene/gt_mesh.ply" "$dst/"

size=$(du -sm "$kit" | cut -f1)
echo "== $kit: ${size} MiB ($(ls "$kit/tests" | wc -l) test binaries)"
[ "$size" -lt 64 ] || { echo "the kit is over 64 MiB: a device call cannot carry it" >&2; exit 1; }
