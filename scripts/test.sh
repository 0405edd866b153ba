#!/usr/bin/env bash
# Installs what gs2m's tests need (lavapipe, a virtualenv with the wheel) and runs every test:
# the cargo tests (each kernel against the f64 reference, on the GPU path users run) and pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

# 1. A Vulkan driver: Mesa's lavapipe runs the kernels on the CPU when there is no GPU.
if ! ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1; then
    echo "== installing Mesa lavapipe (mesa-vulkan-drivers libvulkan1)"
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
fi
# Chromium (headless, WebGL through SwiftShader) loads the viewer's page in its tests.
if ! command -v chromium >/dev/null 2>&1; then
    echo "== installing chromium (the viewer's browser test)"
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends chromium fonts-liberation >/dev/null
fi
export GS2M_ADAPTER="${GS2M_ADAPTER:-cpu}"

# 2. Python: a virtualenv with the test tools and gs2m itself (built by maturin, release).
if [ -z "${VIRTUAL_ENV:-}" ]; then
    [ -x .venv/bin/python ] || python3 -m venv .venv
    # shellcheck disable=SC1091
    . .venv/bin/activate
fi
python -m pip install -q --upgrade pip >/dev/null
python -m pip install -q "maturin>=1.7,<2" pytest mypy scikit-image pygltflib playwright
echo "== building the gs2m wheel (with the batch and viewer extras)"
python -m pip install -q "$root[batch,viewer]"

# 3. Rust: formatting and lints, then every kernel against the reference, gradients against finite
#    differences (tests/registry.rs checks every kernel and shared struct without a GPU).
cargo fmt --all --check
cargo clippy --all-targets -- -D warnings
# Production code must not reach the f64 oracle: the core builds without its `reference` feature.
cargo check -q -p gs2m-core --no-default-features
echo "== cargo test (adapter: $GS2M_ADAPTER)"
cargo test --release -p gs2m-core

# 4. Python: the public API and the CLI; the stubs must match the native module.
echo "== pytest"
python -m mypy.stubtest gs2m._core --ignore-missing-stub
cd "$root/tests" && python -m pytest -q "$root/tests"
