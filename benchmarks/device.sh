#!/usr/bin/env bash
# The device check, run on a borrowed GPU machine from the repository root with the kit that
# benchmarks/device_prepare.sh built (carried beside the working tree). It installs only from the
# kit, runs the cargo test binaries and a pytest subset on the adapter, times the benchmarks
# (device_bench.py) and writes one JSON, in under 10 minutes on an H100.
#
#   bash benchmarks/device.sh [--adapter NAME] [--quick] [--kit DIR] [--out DIR]
#
# --adapter: part of an adapter's name, or "cpu"; default GS2M_ADAPTER, else the first discrete
# GPU. --quick (to know it works before a GPU is at hand, on lavapipe: --adapter cpu --quick):
# the test binaries render, registry, loss and tsdf, pytest's test_render.py, and the small
# benchmark sizes. --out: where device.json and the logs go (default $OUT, else device-out).
set -uo pipefail
cd "$(dirname "$0")/.."
adapter=${GS2M_ADAPTER:-}; quick=0; kit=.device_kit; out=${OUT:-device-out}
while [ $# -gt 0 ]; do
    case "$1" in
        --adapter) adapter=$2; shift 2 ;;
        --quick) quick=1; shift ;;
        --kit) kit=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        *) echo "unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
[ -d "$kit/wheels" ] || { echo "no kit at $kit: run benchmarks/device_prepare.sh here first" >&2; exit 2; }
mkdir -p "$out"
out=$(cd "$out" && pwd); kit=$(cd "$kit" && pwd)
started=$(date +%s)

# 1. A Vulkan loader, and the NVIDIA driver's ICD where the image keeps it aside.
if ! ldconfig -p | grep -q 'libvulkan.so.1'; then
    for f in "$kit"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$icd" ]; then export VK_DRIVER_FILES=$icd; fi

# 2. gs2m and trimesh from the kit, in a folder of their own.
site=$(mktemp -d)
python3 -m pip install -q --no-index --no-deps --no-compile --target "$site" "$kit"/wheels/*.whl || exit 1
export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1 GS2M_SCENES="$kit/scenes"
if [ -z "$adapter" ]; then
    adapter=$(python3 -c 'import gs2m
gpus = [a["name"] for a in gs2m.list_adapters() if a["device_type"] == "DiscreteGpu"]
print(gpus[0] if gpus else "auto")')
fi
export GS2M_ADAPTER=$adapter
python3 -c 'import gs2m, json; print(json.dumps(gs2m.adapter_info()))' | tee "$out/adapter.json"

# 3. The cargo test binaries: every kernel against its oracle, on this adapter.
quick_tests="render registry loss tsdf"
results=()
for packed in "$kit"/tests/*.xz; do
    name=$(basename "$packed" .xz)
    if [ "$quick" = 1 ] && ! grep -qw "$name" <<< "$quick_tests"; then continue; fi
    exe="$site/$name"
    xz -dc "$packed" > "$exe" 2>/dev/null || python3 -c 'import lzma, sys; sys.stdout.buffer.write(lzma.open(sys.argv[1]).read())' "$packed" > "$exe"
    chmod +x "$exe"
    t0=$(date +%s)
    if "$exe" --test-threads=1 > "$out/test_$name.log" 2>&1; then ok=true; else ok=false; fi
    results+=("{\"name\": \"$name\", \"ok\": $ok, \"seconds\": $(( $(date +%s) - t0 ))}")
    echo "cargo test $name: ok=$ok ($(tail -3 "$out/test_$name.log" | grep 'test result' || true))"
done

# 4. A pytest subset through the wheel (the Python binding on this adapter).
subset="tests/test_render.py tests/test_train.py"; [ "$quick" = 1 ] && subset="tests/test_render.py"
t0=$(date +%s)
if python3 -m pytest -q -rs -p no:cacheprovider $subset > "$out/pytest.log" 2>&1 && ! grep -q SKIPPED "$out/pytest.log"; then
    pytest_ok=true
else
    pytest_ok=false
fi
pytest_s=$(( $(date +%s) - t0 ))
echo "pytest $subset: ok=$pytest_ok ($(tail -1 "$out/pytest.log"))"

# 5. The timings.
(cd benchmarks && python3 device_bench.py --scene "$kit/scenes/shiny_courtyard_256" --out "$out/bench.json" --adapter "$adapter" \
    $([ "$quick" = 1 ] && echo --quick)) 2>&1 | tee "$out/bench.log"

python3 - "$out" "$pytest_ok" "$pytest_s" "$(( $(date +%s) - started ))" "[$(IFS=,; echo "${results[*]}")]" <<'PY'
import json, pathlib, sys
out, ok, secs, total, tests = sys.argv[1:]
out = pathlib.Path(out)
bench = json.loads((out / "bench.json").read_text()) if (out / "bench.json").exists() else None
adapter = (out / "adapter.json").read_text().strip()
report = {"adapter": json.loads(adapter) if adapter else None, "cargo_tests": json.loads(tests),
          "pytest": {"ok": ok == "true", "seconds": int(secs)}, "bench": bench, "seconds": int(total)}
(out / "device.json").write_text(json.dumps(report, indent=1))
failed = [t["name"] for t in report["cargo_tests"] if not t["ok"]] + ([] if report["pytest"]["ok"] else ["pytest"])
print(f"device.json written ({report['seconds']} s); failed: {failed or 'none'}")
sys.exit(1 if failed or bench is None or adapter == "" else 0)
PY
