"""gs2m.Trainer on a downscaled development scene through the installed wheel."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from _png import scene_dir

import gs2m

SCENE = scene_dir("shiny_courtyard_256")
pytestmark = pytest.mark.skipif(SCENE is None, reason="shared/scenes is not available")


@pytest.fixture(scope="module")
def dataset():
    # 32×32 views: the object with its mask (the alpha), true poses.
    return gs2m.load_dataset(SCENE, split="train", downscale=8)


def _config(iterations: int) -> gs2m.TrainConfig:
    # The material stage (3 renders an iteration) is covered by tests/test_reconstruct.py and the
    # core's tests; these runs stay in the cheaper "w/o BRDF" variant.
    base = gs2m.TrainConfig(init_points=2000, materials=False).scaled(iterations)
    return dataclasses.replace(base, densify_every=25, trim_every=100, opacity_reset_every=0, sh_up_every=50)


def _psnr(trainer: gs2m.Trainer, dataset) -> float:
    errs = []
    for cam, image, mask in zip(dataset.cameras, dataset.images, dataset.masks):
        out = trainer.render(cam)["color"]
        errs.append(np.mean((out - image * mask[..., None]) ** 2))
    return float(-10 * np.log10(np.mean(errs)))


@pytest.fixture(scope="module")
def trained(dataset):
    trainer = gs2m.Trainer(dataset, _config(200))
    before = _psnr(trainer, dataset)
    steps: list = []
    last = trainer.train(callback=steps.append, progress=False)
    return trainer, before, steps, last


def test_training_lowers_the_loss_and_raises_psnr(dataset, trained):
    trainer, before, steps, last = trained
    after = _psnr(trainer, dataset)
    assert last["iteration"] == 200 and len(steps) == 200
    # The photometric term: the total also gains L_plane when the geometry stage starts.
    first = np.mean([s["l1"] for s in steps[:10]])
    final = np.mean([s["l1"] for s in steps[-10:]])
    assert final < 0.6 * first, (first, final)
    assert after > before + 6.0, (before, after)
    assert steps[-1]["alpha_bce"] > 0  # the masks drive the alpha loss
    assert trainer.num_gaussians != 2000


def test_held_out_psnr_and_ssim_improve_with_training(dataset, trained):
    """gs2m.evaluate_views on the 8 test views (never trained on), before and after 200 iterations."""
    test = gs2m.load_dataset(SCENE, split="test", downscale=8)
    before = gs2m.evaluate_views(gs2m.Trainer(dataset, _config(200)), test)
    after = gs2m.evaluate_views(trained[0], test)
    assert after["num_views"] == len(test.cameras) == 8
    for r in (before, after):
        assert math.isfinite(r["psnr"]) and 0.0 <= r["ssim"] <= 1.0
        assert all(math.isfinite(v["psnr"]) and 0.0 <= v["ssim"] <= 1.0 for v in r["views"])
    # Measured 7.3 dB / SSIM 0.01 untrained, 22.1 dB / 0.89 after 200 iterations (lavapipe).
    assert after["psnr"] > before["psnr"] + 10.0, (before["psnr"], after["psnr"])
    assert after["ssim"] > before["ssim"] + 0.5, (before["ssim"], after["ssim"])


def test_resume_reproduces_the_uninterrupted_run(dataset, tmp_path):
    cfg = _config(60)
    a = gs2m.Trainer(dataset, cfg)
    for _ in range(30):
        a.step()
    a.save_checkpoint(tmp_path / "run.ckpt")
    b = gs2m.Trainer.resume(tmp_path / "run.ckpt", dataset, cfg)
    profiled = gs2m.Trainer.resume(tmp_path / "run.ckpt", dataset, cfg, profile=True)
    assert b.iteration == profiled.iteration == 30
    for _ in range(30):
        assert a.step() == b.step() == profiled.step()
    assert profiled.last_profile()["rasterize_backward"] > 0
    a.export_splats(tmp_path / "a.ply")
    b.export_splats(tmp_path / "b.ply")
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()


def test_exported_splats_use_the_inria_layout(dataset, tmp_path):
    trainer = gs2m.Trainer(dataset, _config(5))
    trainer.train(progress=False)
    path = tmp_path / "splats.ply"
    trainer.export_splats(path)
    header = path.read_bytes().split(b"end_header\n")[0].decode()
    names = [line.split()[-1] for line in header.splitlines() if line.startswith("property")]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[9:54] == [f"f_rest_{i}" for i in range(45)]
    assert names[54:62] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert names[62:] == ["albedo_0", "albedo_1", "albedo_2", "roughness", "metallic"]
    assert f"element vertex {trainer.num_gaussians}" in header
    assert not list(tmp_path.glob(".*tmp*"))


def test_config_fields_and_defaults_are_the_cores():
    from gs2m import _core

    core = _core.train_config_defaults()
    ours = {f.name: f.default for f in dataclasses.fields(gs2m.TrainConfig)}
    assert list(ours) == list(core)  # same fields, same order
    assert ours == core
    # The core's f32 defaults arrive as their shortest decimals, not as widened binary fractions.
    assert gs2m.TrainConfig().lr_means == 1.6e-4 and gs2m.TrainConfig().mv_ncc_weight == 0.15


def test_unknown_config_field_is_rejected(dataset):
    from gs2m import _core
    from gs2m.training import _views

    with pytest.raises(ValueError, match="not_a_field"):
        _core.Trainer(_views(dataset), None, None, {"not_a_field": 1}, ncc_scale=dataset.ncc_scale)


def test_a_learned_metallic_needs_the_material_stage(dataset):
    cfg = dataclasses.replace(_config(10), learn_metallic=True, materials=False)
    with pytest.raises(gs2m.InputError, match="learn_metallic.*material stage"):
        gs2m.Trainer(dataset, cfg)


def test_ncc_images_of_the_wrong_size_are_an_input_error(dataset):
    assert dataset.ncc_scale == 2  # downscale 8: NCC at twice the training size
    bad = list(dataset.ncc_images)
    bad[3] = bad[3][:-2]
    with pytest.raises(gs2m.InputError, match=dataset.cameras[3].name):
        gs2m.Trainer(dataclasses.replace(dataset, ncc_images=bad), _config(10))


def test_a_corrupt_checkpoint_is_an_input_error(dataset, tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(gs2m.InputError, match="checkpoint"):
        gs2m.Trainer.resume(bad, dataset, _config(10))


def test_extract_mesh_renders_and_fuses_a_trained_scene(trained, tmp_path):
    import trimesh

    trainer = trained[0]
    mesh = gs2m.extract_mesh(trainer, keep=0, out=tmp_path / "mesh.ply")
    assert len(mesh.faces) > 100
    gt = trimesh.load(SCENE / "gt_mesh.ply")
    lo, hi = gt.bounds
    margin = 0.25 * (hi - lo).max()
    inside = np.all((mesh.vertices > lo - margin) & (mesh.vertices < hi + margin), axis=1)
    assert inside.mean() > 0.95, inside.mean()
    assert trimesh.load(tmp_path / "mesh.ply").faces.shape == mesh.faces.shape
    # A masked scene often holds several objects: by default none of them is dropped as a floater.
    by_default = gs2m.extract_mesh(trainer)
    assert len(by_default.faces) == len(gs2m.extract_mesh(trainer, keep=gs2m.mesh.MASKED_MIN_FACES).faces)
    assert len(by_default.faces) >= len(gs2m.extract_mesh(trainer, keep="largest").faces)


def test_the_first_surface_depth_lies_in_front_of_the_blend_and_is_what_extraction_fuses(trained, tmp_path):
    """Trainer.render(first_surface=q): the depth where the accumulated opacity reaches q; at 0.3
    it is nearer than at 0.5 where the blend has layers, colour and alpha are unchanged."""
    trainer = trained[0]
    cam = trainer.dataset.cameras[0]
    plane, early, median = (trainer.render(cam, first_surface=q) for q in (None, 0.3, 0.5))
    assert np.array_equal(plane["color"], early["color"]) and np.array_equal(plane["alpha"], early["alpha"])
    opaque = plane["alpha"] > 0.5
    assert opaque.sum() > 100 and (early["depth"][opaque] > 0).all() and (median["depth"][opaque] > 0).all()
    assert np.median(early["depth"][opaque] - median["depth"][opaque]) <= 0
    assert np.mean(np.abs(early["depth"][opaque] - plane["depth"][opaque]) > 1e-4) > 0.1
    assert gs2m.mesh.SURFACE_OPACITY == 0.3
    blend = gs2m.extract_mesh(trainer, surface_opacity=0)
    assert len(blend.faces) != len(gs2m.extract_mesh(trainer).faces)
    for bad in (0.6, -0.1, True):
        with pytest.raises(gs2m.InputError, match=r"surface_opacity must be a number in \[0, 0.5\]"):
            gs2m.extract_mesh(trainer, surface_opacity=bad)


def test_a_profiled_step_reports_its_passes_within_its_wall_time(dataset):
    cfg = dataclasses.replace(_config(30), densify_from=3, densify_every=4)
    plain = gs2m.Trainer(dataset, cfg)
    assert plain.last_profile() == {}
    trainer = gs2m.Trainer(dataset, cfg, profile=True)
    for _ in range(5):
        t0 = time.perf_counter()
        report = trainer.step()
        wall_ms = 1e3 * (time.perf_counter() - t0)
        assert report == plain.step(), "profiling must not change the run"
        profile = trainer.last_profile()
        for kernel in ("project", "sort_pairs", "rasterize", "rasterize_backward", "ssim_map", "adam_step"):
            assert profile.get(kernel, 0.0) > 0.0, (kernel, profile)
        assert ("refine" in profile) == (trainer.iteration == 4), profile  # the one densification
        assert all(ms >= 0.0 for ms in profile.values())
        assert sum(profile.values()) <= wall_ms, (profile, wall_ms)
