"""`gs2m reconstruct` end to end on the bundled sample, re-runs, resume, and every bad input.

The end-to-end run is cut down (30 iterations at 63×63) so the module stays under ~3 minutes on
two CPU cores with lavapipe; the full-size numbers are in the commit message / README.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _png import scene_dir, write_png

import gs2m
from gs2m.cli import main
from gs2m.reconstruct import ReconstructOptions, prepare_inputs
from gs2m.sfm import align_similarity

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "examples" / "sample"
SCENE = scene_dir("ground_checker_256")
SHINY = scene_dir("shiny_courtyard_256")
FAST = ["--preset", "fast", "--iterations", "30", "--resolution", "64", "--quiet"]
#: Chamfer bound (scene units; the ground disk + objects span a 6.34-unit diagonal, so 0.35 is 5.5 %)
#: of the cut-down run after aligning the SfM frame to the true cameras. Measured 0.20–0.305 at 30
#: iterations / 63 px over runs (SfM's multi-threaded matching varies from run to run); the
#: README's `--preset fast` run (150 iterations, 127 px) measured 0.10.
CHAMFER_BOUND = 0.35


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """One run of the cut-down sample as a user starts it: the `gs2m` command in a process of its own
    on a headless machine (no XDG_RUNTIME_DIR), its console kept. Returns (tmp dir, exit code)."""
    tmp = tmp_path_factory.mktemp("e2e")
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    args = ["reconstruct", str(SAMPLE), "--out", str(tmp / "mesh.ply"), *FAST[:-1], "--log-json", str(tmp / "log.jsonl")]
    done = subprocess.run([sys.executable, "-m", "gs2m.cli", *args], env=env, capture_output=True, text=True,
                          timeout=900)
    (tmp / "console.txt").write_text(done.stdout + done.stderr)
    return tmp, done.returncode


def test_sample_is_small_photos_only():
    files = sorted(SAMPLE.iterdir())
    assert len(files) == 24 and all(f.suffix == ".png" for f in files)
    assert sum(f.stat().st_size for f in files) < 5 * 2**20


def test_end_to_end_mesh_outputs_and_report(e2e):
    tmp, code = e2e
    assert code == 0
    wd = tmp / "mesh_gs2m"
    mesh = trimesh.load(tmp / "mesh.ply", process=False)
    assert len(mesh.faces) > 1000 and mesh.visual.kind == "vertex"
    report = json.loads((wd / "report.json").read_text())
    assert report["status"] == "finished"
    assert report["mesh"]["watertight"] == mesh.is_watertight  # watertight or reported
    assert report["mesh"]["faces"] == len(mesh.faces)
    assert len(report["inputs"]["registered"]) == 24 and report["inputs"]["rejected"] == []
    assert [s["name"] for s in report["stages"]] == ["sfm", "train", "extract", "export"]
    assert all(s["seconds"] >= 0 for s in report["stages"])
    assert "evaluation" not in report  # a photo folder has no held-out views
    assert report["training"]["iterations"] == 30 and report["training"]["num_gaussians"] > 0
    assert report["adapter"]["name"] and report["memory"]["peak_rss_mib"] > 0
    assert "masks from the images’ alpha channel (undistorted with the SfM cameras)" in report["notices"]
    for name in ("splats.ply", "mesh.glb", "config.toml", "report.md", "loss.png", "preview.png", "cameras/cameras.txt",
                 "cameras/images.txt", "maps/r_000/render.png", "maps/r_000/depth.png", "maps/r_023/normal.png"):
        assert (wd / name).is_file(), name
    md = (wd / "report.md").read_text()
    assert "![loss curve](loss.png)" in md and "![preview](preview.png)" in md and "| train |" in md
    assert report["mesh"]["surface_opacity"] == gs2m.mesh.SURFACE_OPACITY and "depth: first surface at opacity 0.3" in md
    assert (wd / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    events = [json.loads(line) for line in (tmp / "log.jsonl").read_text().splitlines()]
    ends = [e["stage"] for e in events if e["event"] == "stage_end"]
    assert ends == ["sfm", "train", "extract", "export"]
    last = [e for e in events if e["event"] == "progress" and e["iteration"] == 30]
    assert len(last) == 1 and 5.0 < last[0]["psnr"] < 60.0, last  # the training bar's running PSNR
    assert events[-1]["event"] == "summary"


def test_the_textured_glb_loads_and_agrees_with_the_mesh(e2e):
    """mesh.glb beside --out: trimesh and pygltflib load it, its base colour is a real texture that
    matches the PLY's vertex colours, and the fast preset (no materials) has roughness 1, metallic 0."""
    import pygltflib

    tmp, code = e2e
    assert code == 0
    scene = trimesh.load(tmp / "mesh.glb")
    geometry = list(scene.geometry.values())
    assert len(geometry) == 1 and len(geometry[0].faces) > 500
    material = geometry[0].visual.material
    texture = np.asarray(material.baseColorTexture.convert("RGB"), np.float64) / 255
    assert texture.shape[:2] == (1024, 1024) and texture.std(axis=(0, 1)).min() > 0.02
    gltf = pygltflib.GLTF2().load(str(tmp / "mesh.glb"))
    pbr = gltf.materials[0].pbrMetallicRoughness
    assert pbr.baseColorTexture is not None and pbr.metallicRoughnessTexture is None
    assert pbr.roughnessFactor == 1.0 and pbr.metallicFactor == 0.0
    glb = json.loads((tmp / "mesh_gs2m" / "report.json").read_text())["mesh"]["glb"]
    # The watertight mesh closes the ground disk underneath, which no camera sees (filled from the vertex
    # colours): 0.76 of the texels were seen when measured.
    assert glb["views"] == 24 and glb["texels_covered"] > 0.6 and glb["vertex_color_error"] < 0.05, glb
    assert "GLB:" in (tmp / "mesh_gs2m" / "report.md").read_text()


def test_the_console_shows_gs2m_and_no_library_noise(e2e):
    """No line says "error" on a successful run (the Vulkan loader's XDG_RUNTIME_DIR complaint) and
    no COLMAP glog line reaches the console: they are in sfm/colmap.log."""
    tmp, code = e2e
    console = (tmp / "console.txt").read_text()
    assert code == 0, console
    glog = re.compile(r"^[IWEF]\d{8} \d\d:\d\d:\d\d", re.M)
    assert not re.search(r"error", console, re.I), console
    assert not glog.search(console), console
    assert "gs2m: done in" in console and "train-view PSNR" in console
    log = (tmp / "mesh_gs2m" / "sfm" / "colmap.log").read_text()
    assert len(glog.findall(log)) > 50 and "Feature extraction" in log


def test_sfm_is_repeatable_with_the_same_seed(e2e, tmp_path):
    """A second structure from motion of the sample, seed 0 as in the e2e run: the same model, bit for bit."""
    from gs2m.sfm import run

    tmp, code = e2e
    assert code == 0
    again = run(SAMPLE, tmp_path / "sfm", quiet=True, seed=0)
    first = tmp / "mesh_gs2m" / "sfm" / "undistorted" / "sparse"
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        assert (again.model_path / "sparse" / name).read_bytes() == (first / name).read_bytes(), name


@pytest.mark.skipif(SCENE is None, reason="shared/scenes/ground_checker_256 not found")
def test_end_to_end_chamfer_after_alignment(e2e):
    """Similarity from SfM camera centres to the true ones (cameras.json), then Chamfer to the GT."""
    tmp, code = e2e
    assert code == 0
    mesh = trimesh.load(tmp / "mesh.ply", process=False)
    images = (tmp / "mesh_gs2m" / "cameras" / "images.txt").read_text().split("\n")
    centres = {}
    for line in images:
        if line and not line.startswith("#"):
            f = line.split()
            q, t = np.array(f[1:5], float), np.array(f[5:8], float)
            R = trimesh.transformations.quaternion_matrix(q)[:3, :3]
            centres[f[9]] = -R.T @ t
    truth = {Path(c["image"]).name: np.array(c["c2w_opencv"])[:3, 3]
             for c in json.loads((SCENE / "cameras.json").read_text())["cameras"] if c["split"] == "train"}
    names = sorted(centres)
    s, R, t = align_similarity(np.array([centres[n] for n in names]), np.array([truth[n] for n in names]))
    mesh.vertices = s * mesh.vertices @ R.T + t
    # The masks (alpha) keep the objects and the ground disk, so the reference is both.
    gt = trimesh.util.concatenate([trimesh.load(SCENE / "gt_mesh.ply"), trimesh.load(SCENE / "gt_ground.ply")])
    result = gs2m.evaluate(mesh, gt, samples=50_000)
    assert result["chamfer"] < CHAMFER_BOUND, result


def test_rerun_skips_finished_stages(e2e, capsys):
    tmp, code = e2e
    assert code == 0
    assert main(["reconstruct", str(SAMPLE), "--out", str(tmp / "mesh.ply"), *FAST]) == 0
    report = json.loads((tmp / "mesh_gs2m" / "report.json").read_text())
    notes = {s["name"]: s["note"] for s in report["stages"]}
    assert notes["sfm"].startswith("skipped") and notes["train"].startswith("skipped")
    assert notes["extract"].startswith("skipped")
    assert report["training"]["materials"] == "off"  # the fast preset leaves the material stage out


def test_surface_opacity_out_of_range_is_refused(tmp_path, capsys):
    assert main(["reconstruct", str(SAMPLE), "--out", str(tmp_path / "m.ply"), *FAST, "--surface-opacity", "0.7"]) != 0
    assert "--surface-opacity must be a number in [0, 0.5]" in capsys.readouterr().err
    assert not (tmp_path / "m.ply").exists()


@pytest.mark.skipif(SHINY is None, reason="shared/scenes/shiny_courtyard_256 not found")
def test_materials_give_brdf_maps_the_light_and_a_pbr_coloured_mesh(tmp_path):
    result = gs2m.reconstruct(SHINY, tmp_path / "m.ply", preset="fast", iterations=24, resolution=32, quiet=True,
                              materials=True, lambda_ref=0.8, train={"init_points": 2000})
    wd = tmp_path / "m_gs2m"
    assert result.report["training"]["materials"].startswith("on (λ_ref 0.8")
    assert result.trainer.config.materials and result.trainer.config.lambda_ref == pytest.approx(0.8)
    assert result.trainer.shaded  # the material stage ran: the maps and the mesh show the PBR image
    for name in ("albedo", "roughness", "metallic", "diffuse", "specular", "render"):
        assert (wd / "maps" / "r_000" / f"{name}.png").is_file(), name
    assert (wd / "envmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = result.trainer.render(result.cameras[0])
    assert out["roughness"].shape == out["alpha"].shape and 0 <= out["roughness"].min() <= out["roughness"].max() <= 1
    assert out["pbr"].shape == out["color"].shape
    light = result.trainer.environment(64)
    assert light.shape == (32, 64, 3) and light.min() >= 0
    assert len(result.mesh.faces) > 0
    assert "materials = true" in (wd / "config.toml").read_text() and "lambda_ref = 0.8" in (wd / "config.toml").read_text()


def test_an_unwritable_log_json_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "m.ply"
    assert main(["reconstruct", str(SAMPLE), "--out", str(out), *FAST, "--log-json", str(tmp_path / "no" / "log.jsonl")]) != 0
    assert "--log-json" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "m_gs2m").exists()


def test_lambda_ref_out_of_range_is_refused(tmp_path, capsys):
    assert main(["reconstruct", str(SAMPLE), "--out", str(tmp_path / "m.ply"), *FAST, "--lambda-ref", "5"]) != 0
    assert "--lambda-ref must be a number in [0, 2]" in capsys.readouterr().err
    assert not (tmp_path / "m.ply").exists()


@pytest.mark.skipif(SHINY is None, reason="shared/scenes/shiny_courtyard_256 not found")
def test_a_nerf_test_split_gives_held_out_psnr_and_ssim(tmp_path):
    """transforms_test.json's 8 views are scored after training (report.json `evaluation`); a re-run reuses it."""
    args = dict(preset="fast", iterations=30, resolution=32, quiet=True, train={"init_points": 2000})
    result = gs2m.reconstruct(SHINY, tmp_path / "m.ply", **args)
    ev = result.report["evaluation"]
    assert ev["split"] == "test" and ev["num_views"] == len(ev["views"]) == 8
    assert math.isfinite(ev["psnr"]) and 0.0 <= ev["ssim"] <= 1.0
    assert [s["name"] for s in result.report["stages"]] == ["load", "train", "evaluate", "extract", "export"]
    wd = tmp_path / "m_gs2m"
    assert json.loads((wd / "report.json").read_text())["evaluation"]["psnr"] == pytest.approx(ev["psnr"])
    assert "held-out PSNR" in (wd / "report.md").read_text()
    again = gs2m.reconstruct(SHINY, tmp_path / "m.ply", **args)
    assert {s["name"]: s["note"] for s in again.report["stages"]}["evaluate"].startswith("skipped")
    assert again.report["evaluation"] == json.loads(json.dumps(ev))


def _copy_sfm(e2e, dest: Path) -> Path:
    """A work directory holding only the finished SfM stage of the e2e run."""
    tmp, code = e2e
    assert code == 0
    src = tmp / "mesh_gs2m"
    dest.mkdir()
    shutil.copytree(src / "sfm", dest / "sfm")
    state = json.loads((src / "state.json").read_text())
    (dest / "state.json").write_text(json.dumps({"inputs": state["inputs"]}))
    return dest


def test_ctrl_c_checkpoints_then_resume_finishes(e2e, tmp_path, monkeypatch, capsys):
    wd = _copy_sfm(e2e, tmp_path / "wd")
    real_step = gs2m.Trainer.step

    def interrupted(self):
        if self.iteration == 5:
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(gs2m.Trainer, "step", interrupted)
    args = ["reconstruct", str(SAMPLE), "--out", str(tmp_path / "m.ply"), "--workdir", str(wd), "--preset", "fast",
            "--iterations", "10", "--resolution", "64", "--quiet"]
    assert main(args) == 130
    assert "--resume" in capsys.readouterr().err
    assert (wd / "checkpoints" / "train.ckpt").is_file() and not (tmp_path / "m.ply").exists()
    assert json.loads((wd / "report.json").read_text())["status"] == "interrupted"
    monkeypatch.setattr(gs2m.Trainer, "step", real_step)
    result = gs2m.reconstruct(SAMPLE, tmp_path / "m.ply", workdir=str(wd), preset="fast", iterations=10,
                              resolution=64, resume=True)
    bar = capsys.readouterr().err
    assert "psnr=" in bar and "psnr=nan" not in bar  # the resumed bar measures at once
    assert result.trainer.iteration == 10 and (tmp_path / "m.ply").is_file()
    assert {s["name"]: s["note"] for s in result.report["stages"]}["train"] == "resumed at iteration 5"
    assert isinstance(result, gs2m.Result) and len(result.cameras) == 24 and len(result.mesh.faces) > 0


def test_nan_loss_stops_with_a_pointer_to_resume(e2e, tmp_path, monkeypatch, capsys):
    wd = _copy_sfm(e2e, tmp_path / "wd")
    real_step = gs2m.Trainer.step

    def diverging(self):
        if self.iteration == 4:  # what the core raises when the loss is not finite
            raise gs2m.InputError("training: the loss became NaN at iteration 5; lower the learning rates or "
                                  "resume from the last checkpoint")
        return real_step(self)

    monkeypatch.setattr(gs2m.Trainer, "step", diverging)
    code = main(["reconstruct", str(SAMPLE), "--out", str(tmp_path / "m.ply"), "--workdir", str(wd), "--preset", "fast",
                 "--iterations", "10", "--resolution", "64", "--checkpoint-every", "2", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "loss became NaN" in err and "--resume" in err and "iteration 4" in err
    assert not (tmp_path / "m.ply").exists()
    assert json.loads((wd / "report.json").read_text())["status"] == "failed"


@pytest.mark.parametrize("error, code, needle", [
    (gs2m.DeviceLostError("the GPU device was lost (driver reset)"), 5, "--resume"),
    (gs2m.GpuError("shader validation failed"), 1, "internal error"),
    (RuntimeError("an unexpected failure"), 1, "please report it"),
])
def test_device_loss_and_internal_errors_have_their_own_exit_codes(e2e, tmp_path, monkeypatch, capsys, error, code,
                                                                   needle):
    """Exit 2 means bad input (``--help``); a lost device and a bug in gs2m say what they are."""
    wd = _copy_sfm(e2e, tmp_path / "wd")

    def failing(self):
        raise error

    monkeypatch.setattr(gs2m.Trainer, "step", failing)
    assert main(["reconstruct", str(SAMPLE), "--out", str(tmp_path / "m.ply"), "--workdir", str(wd), "--preset", "fast",
                 "--iterations", "4", "--resolution", "64", "--quiet"]) == code
    err = capsys.readouterr().err
    assert str(error) in err and needle in err


def test_help_lists_every_exit_code(capsys):
    from gs2m.cli import Exit

    with pytest.raises(SystemExit):
        main(["reconstruct", "--help"])
    codes = " ".join(capsys.readouterr().out.split()).split("Exit codes:")[1]
    for member in Exit:
        assert re.search(rf"(^|, ){member.value} [A-Za-z]", codes.strip()), (member, codes)


def test_import_does_not_need_posix_modules():
    """``import gs2m`` on Windows: no POSIX-only module (``resource``, ``fcntl``) at import time."""
    code = "import sys; sys.modules['resource'] = sys.modules['fcntl'] = None; import gs2m, gs2m.cli; print('ok')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_a_truncated_cameras_bin_is_refused(e2e, tmp_path, capsys):
    """The SfM workspace with its cameras.bin cut inside the parameters: exit 2 naming the file, nothing trained."""
    tmp, code = e2e
    assert code == 0
    ws = tmp_path / "ws"
    shutil.copytree(tmp / "mesh_gs2m" / "sfm" / "undistorted", ws)
    cameras = ws / "sparse" / "cameras.bin"
    cameras.write_bytes(cameras.read_bytes()[:-16])
    _fails(capsys, [str(ws), "--out", str(tmp_path / "m.ply"), *FAST], 2, "cameras.bin", "truncated")
    _no_output(tmp_path)


# --------------------------------------------------------------------------- bad input


def _fails(capsys, args, code, *needles):
    assert main(["reconstruct", *args]) == code
    err = capsys.readouterr().err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def _no_output(tmp_path: Path) -> None:
    assert not (tmp_path / "m.ply").exists() and not (tmp_path / "m_gs2m").exists()


def test_missing_and_empty_folder(tmp_path, capsys):
    _fails(capsys, [str(tmp_path / "nope"), "--out", str(tmp_path / "m.ply")], 2, "does not exist", "check the path")
    (tmp_path / "empty").mkdir()
    _fails(capsys, [str(tmp_path / "empty"), "--out", str(tmp_path / "m.ply")], 2, "is empty", "copy the photos")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    _fails(capsys, [str(tmp_path / "other"), "--out", str(tmp_path / "m.ply")], 2, "no photos")
    _no_output(tmp_path)


def test_one_image(tmp_path, capsys):
    (tmp_path / "one").mkdir()
    write_png(tmp_path / "one" / "a.png", np.zeros((16, 16, 3), np.uint8))
    _fails(capsys, [str(tmp_path / "one"), "--out", str(tmp_path / "m.ply")], 2, "1 photo;", "at least 3")
    _no_output(tmp_path)


def test_corrupt_image(tmp_path, capsys):
    d = tmp_path / "photos"
    d.mkdir()
    for i in range(3):
        write_png(d / f"{i}.png", np.full((16, 16, 3), 40 * i, np.uint8))
    (d / "3.jpg").write_bytes(b"this is not a jpeg")
    _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "3.jpg", "cannot be read", "Re-export")
    _no_output(tmp_path)


def test_mixed_image_sizes_are_refused(tmp_path, capsys):
    d = tmp_path / "photos"
    d.mkdir()
    for i, size in enumerate((16, 16, 24)):
        write_png(d / f"{i}.png", np.zeros((size, size, 3), np.uint8))
    _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "2 different sizes", "16x16", "24x24", "Resize")
    _no_output(tmp_path)


def test_unregistrable_photos_stop_and_name_them(tmp_path, capsys):
    d = tmp_path / "noise"
    d.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png", "c.png"):
        write_png(d / name, rng.integers(0, 256, (96, 96, 3), dtype=np.uint8))
    err = _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "structure from motion")
    assert "overlap" in err
    assert "the last messages of colmap.log:\n  W" in err  # COLMAP's own warnings, from the log file
    _no_output(tmp_path)


def test_bad_transforms_json(tmp_path, capsys):
    d = tmp_path / "nerf"
    d.mkdir()
    write_png(d / "a.png", np.zeros((8, 8, 3), np.uint8))
    (d / "transforms.json").write_text(json.dumps({"camera_angle_x": 0.8, "frames": []}))
    _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "transforms.json", "frames")
    frame = {"file_path": "a.png", "transform_matrix": [[1, 0, 0], [0, 1, 0]]}
    (d / "transforms.json").write_text(json.dumps({"camera_angle_x": 0.8, "frames": [frame]}))
    _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "transforms.json")
    frame = {"file_path": "missing.png", "transform_matrix": np.eye(4).tolist()}
    (d / "transforms.json").write_text(json.dumps({"camera_angle_x": 0.8, "frames": [frame]}))
    _fails(capsys, [str(d), "--out", str(tmp_path / "m.ply")], 2, "missing.png", "not found")
    assert not (tmp_path / "m.ply").exists() and not (tmp_path / "m_gs2m").exists()


def test_distorted_colmap_workspace_is_undistorted(e2e, tmp_path):
    """A COLMAP model with a SIMPLE_RADIAL camera (the e2e SfM's raw model) is undistorted, not refused."""
    tmp, code = e2e
    assert code == 0
    ws = tmp_path / "ws"
    shutil.copytree(SAMPLE, ws / "images")
    shutil.copytree(tmp / "mesh_gs2m" / "sfm" / "sparse" / "0", ws / "sparse" / "0")
    notes: list[str] = []
    inputs = prepare_inputs(ws, tmp_path / "wd", ReconstructOptions(resolution=64), notice=notes.append)
    assert inputs.format == "colmap" and len(inputs.dataset.cameras) == 24
    assert any("undistorted to PINHOLE" in n for n in notes) and any("downscale x4" in n for n in notes)


def test_unsupported_colmap_camera_model(tmp_path, capsys):
    """A COLMAP model that cannot be read or undistorted: a clear error naming the model folder."""
    ws = tmp_path / "ws"
    (ws / "images").mkdir(parents=True)
    (ws / "sparse" / "0").mkdir(parents=True)
    write_png(ws / "images" / "a.png", np.zeros((8, 8, 3), np.uint8))
    (ws / "sparse" / "0" / "cameras.txt").write_text("1 NOT_A_MODEL 8 8 4 4 4\n")
    (ws / "sparse" / "0" / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.png\n\n")
    (ws / "sparse" / "0" / "points3D.txt").write_text("")
    _fails(capsys, [str(ws), "--out", str(tmp_path / "m.ply")], 2, str(ws / "sparse" / "0"))
    assert not (tmp_path / "m.ply").exists()


def test_output_path_not_writable(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    _fails(capsys, [str(SAMPLE), "--out", str(tmp_path / "file" / "m.ply")], 2, "is a file, not a folder")
    _fails(capsys, [str(SAMPLE), "--out", str(tmp_path / "m.obj")], 2, "PLY")


def test_no_gpu_adapter(tmp_path, capsys):
    _fails(capsys, [str(SAMPLE), "--out", str(tmp_path / "m.ply"), "--adapter", "no-such-gpu-xyz"], 3, "no-such-gpu-xyz")
    _no_output(tmp_path)


@pytest.mark.skipif(SCENE is None, reason="shared/scenes/ground_checker_256 not found")
def test_scene_over_the_adapter_memory_is_refused_before_allocating(tmp_path, capsys):
    args = [str(SCENE), "--out", str(tmp_path / "m.ply"), "--resolution", "32", "--max-gaussians", "100000000"]
    _fails(capsys, args, 4, "--max-gaussians", "per-buffer limit")
    _no_output(tmp_path)


def test_config_file_and_bad_options(tmp_path, capsys):
    (tmp_path / "c.toml").write_text('preset = "fast"\nbogus = 1\n')
    _fails(capsys, [str(SAMPLE), "--config", str(tmp_path / "c.toml")], 2, "unknown option 'bogus'")
    (tmp_path / "c.toml").write_text('preset = "fast"\ntrain.not_a_field = 1\n')
    _fails(capsys, [str(SAMPLE), "--config", str(tmp_path / "c.toml")], 2, "train.not_a_field")
    _fails(capsys, [str(SAMPLE), "--config", str(tmp_path / "none.toml")], 2, "does not exist")
    with pytest.raises(gs2m.InputError, match="unknown option"):
        gs2m.reconstruct(SAMPLE, iterationz=3)
