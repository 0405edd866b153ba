"""gs2m.render / render_backward through the installed wheel, against a numpy evaluation."""

from __future__ import annotations

import doctest
import os
import subprocess
import sys

import numpy as np
import pytest

import gs2m
import gs2m.rendering as render_module


def _scene(seed: int = 0, n: int = 5):
    rng = np.random.default_rng(seed)
    means = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(2.5, 4.0, n)])
    quats = rng.normal(size=(n, 4))
    scales = np.column_stack([rng.uniform(0.15, 0.3, n), rng.uniform(0.1, 0.25, n), np.full(n, 0.02)])
    opacities = rng.uniform(0.3, 0.8, n)
    colors = rng.uniform(0.1, 0.9, (n, 3))
    viewmat = np.eye(4)
    K = np.array([[40.0, 0, 18.3], [0, 42.0, 14.1], [0, 0, 1]])
    return means, quats, scales, opacities, colors, viewmat, K, 37, 29


def _rot(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _numpy_render(means, quats, scales, opacities, colors, viewmat, K, W, H):
    """The same formulas in float64 numpy (every Gaussian at every pixel; no tile culling
    matters here because all Gaussians are small and inside the image)."""
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    C = -R.T @ t
    recs = []
    for i in range(len(means)):
        p = R @ means[i] + t
        Rq = _rot(quats[i])
        M = Rq * scales[i]
        cov = R @ M @ M.T @ R.T
        J = np.array([[fx / p[2], 0, -fx * p[0] / p[2] ** 2], [0, fy / p[2], -fy * p[1] / p[2] ** 2]])
        c2 = J @ cov @ J.T + 0.3 * np.eye(2)
        k = int(np.argmin(scales[i]))
        n = Rq[:, k] * (1 if Rq[:, k] @ (C - means[i]) >= 0 else -1)
        recs.append((p[2], np.array([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy]), np.linalg.inv(c2),
                     opacities[i], colors[i], R @ n, n @ (C - means[i])))
    recs.sort(key=lambda r: r[0])
    color = np.zeros((H, W, 3)); normal = np.zeros((H, W, 3)); dist = np.zeros((H, W)); T = np.ones((H, W))
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    for _, m, conic, o, c, nc, d in recs:
        dx, dy = xs - m[0], ys - m[1]
        power = -0.5 * (conic[0, 0] * dx * dx + conic[1, 1] * dy * dy) - conic[0, 1] * dx * dy
        a = np.minimum(0.99, o * np.exp(power))
        a = np.where(a < 1 / 255, 0.0, a)
        w = a * T
        color += w[..., None] * c; normal += w[..., None] * nc; dist += w * d
        T = T * (1 - a)
    ray = np.stack([(xs - cx) / fx, (ys - cy) / fy, np.ones_like(xs)], -1)
    den = -(normal * ray).sum(-1)
    depth = np.where(den > 1e-8, dist / np.where(den > 1e-8, den, 1), 0)
    return {"color": color, "alpha": 1 - T, "normal": normal, "distance": dist, "depth": depth}


def test_render_matches_a_numpy_evaluation_of_the_same_formulas():
    args = _scene()
    out = gs2m.render(*args)
    ref = _numpy_render(*args)
    assert out["color"].shape == (29, 37, 3) and out["color"].dtype == np.float32
    assert ref["alpha"].max() > 0.5
    for key in ("color", "alpha", "normal", "distance"):
        np.testing.assert_allclose(out[key], ref[key], atol=2e-4, err_msg=key)
    covered = ref["alpha"] > 0.3
    np.testing.assert_allclose(out["depth"][covered], ref["depth"][covered], rtol=1e-3)
    assert (out["radii"] > 0).all() and (out["visible"] > 0).all()


def test_background_goes_into_color_only():
    args = _scene(1)
    plain = gs2m.render(*args)
    bg = gs2m.render(*args, background=[0.2, 0.4, 0.6])
    expected = plain["color"] + (1 - plain["alpha"])[..., None] * np.array([0.2, 0.4, 0.6], np.float32)
    np.testing.assert_allclose(bg["color"], expected, atol=1e-5)
    np.testing.assert_array_equal(bg["normal"], plain["normal"])
    np.testing.assert_array_equal(bg["depth"], plain["depth"])


def test_features_and_sh_shapes():
    means, quats, scales, opacities, colors, viewmat, K, W, H = _scene(2)
    feats = np.random.default_rng(0).uniform(size=(len(means), 4))
    sh = np.random.default_rng(1).normal(scale=0.2, size=(len(means), 16, 3))
    out = gs2m.render(means, quats, scales, opacities, sh, viewmat, K, W, H, sh_degree=3, features=feats)
    assert out["features"].shape == (H, W, 4)
    # Blending a constant feature gives back alpha.
    ones = gs2m.render(means, quats, scales, opacities, colors, viewmat, K, W, H, features=np.ones((len(means), 1)))
    np.testing.assert_allclose(ones["features"][..., 0], ones["alpha"], atol=1e-5)


def test_render_backward_matches_finite_differences_of_render_on_colors():
    args = list(_scene(3))
    v = np.random.default_rng(4).normal(size=(29, 37, 3)).astype(np.float32)
    grads = gs2m.render_backward(*args, grad_outputs={"color": v})
    assert set(grads) >= {"means", "quats", "scales", "opacities", "colors", "means2d", "means2d_abs"}
    # Colour enters linearly, so a finite difference in float32 is exact up to rounding.
    base = args[4].copy()
    for i, c in [(0, 0), (3, 2)]:
        eps = 1e-2
        plus, minus = base.copy(), base.copy()
        plus[i, c] += eps
        minus[i, c] -= eps
        args[4] = plus
        lp = float((gs2m.render(*args)["color"] * v).sum())
        args[4] = minus
        lm = float((gs2m.render(*args)["color"] * v).sum())
        args[4] = base
        assert grads["colors"][i, c] == pytest.approx((lp - lm) / (2 * eps), rel=2e-3, abs=1e-3)
    assert np.abs(grads["means"]).sum() > 0 and (grads["means2d_abs"] >= np.abs(grads["means2d"]) - 1e-6).all()


@pytest.mark.parametrize(
    "change, name",
    [
        (lambda a: a.__setitem__(0, np.zeros((5, 2))), "means"),
        (lambda a: a.__setitem__(1, np.zeros((4, 4))), "quats"),
        (lambda a: a.__setitem__(2, -np.ones((5, 3))), "scales"),
        (lambda a: a.__setitem__(3, np.full(5, np.nan)), "opacities"),
        (lambda a: a.__setitem__(4, np.array(["a"] * 15).reshape(5, 3)), "colors"),
        (lambda a: a.__setitem__(6, np.eye(4)), "K"),
        (lambda a: a.__setitem__(0, np.zeros((0, 3))), "empty"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_argument(change, name):
    args = list(_scene())
    change(args)
    with pytest.raises(ValueError, match=name):
        gs2m.render(*args)


def test_unknown_grad_output_key_is_rejected():
    with pytest.raises(ValueError, match="unknown key"):
        gs2m.render_backward(*_scene(), grad_outputs={"colour": np.zeros((29, 37, 3))})


def test_adapter_info_reports_the_cpu_adapter():
    info = gs2m.adapter_info("cpu")
    assert info["device_type"] == "Cpu" and info["backend"] == "Vulkan"
    assert "llvmpipe" in info["name"].lower()
    # lavapipe has subgroups of 8, which the rasterizer backward uses; GS2M_PORTABLE=1 turns them off.
    assert info["features_enabled"] == ([] if os.environ.get("GS2M_PORTABLE") else ["subgroup"])
    assert info["limits"]["max_storage_buffers_per_shader_stage"] == 10  # requested: 8 + parameters + 1


def test_gs2m_portable_opens_the_core_wgsl_path():
    code = "import gs2m; print(gs2m.adapter_info('cpu')['features_enabled'])"
    env = {**os.environ, "GS2M_PORTABLE": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_unknown_adapter_raises_adapter_error_listing_the_available_ones():
    with pytest.raises(gs2m.AdapterError, match="available adapters"):
        gs2m.adapter_info("no-such-gpu-xyz")


def test_cli_devices_lists_adapters(capsys):
    from gs2m.cli import main

    assert main(["devices", "--adapter", "cpu"]) == 0
    assert "llvmpipe" in capsys.readouterr().out.lower()


def test_docstring_examples_run():
    result = doctest.testmod(render_module)
    assert result.attempted >= 1 and result.failed == 0


def test_public_api_is_documented():
    for name in gs2m.__all__:
        obj = getattr(gs2m, name)
        if name != "__version__":
            assert obj.__doc__ and len(obj.__doc__.strip()) > 20, name
