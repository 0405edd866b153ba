"""`gs2m view` and `gs2m reconstruct --viewer` in a real browser: Debian's chromium driven by
Playwright, WebGL through SwiftShader (no GPU), against a cut-down run of the bundled sample.

The browser sees the viewer only through its page: the tests click its checkboxes and pick a
training camera in its "Look through" list, as a person would. Like tests/test_reconstruct.py the
run is cut down (30 iterations at 63×63, no GLB) so the module stays around 3 minutes on two cores.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import playwright.sync_api as playwright  # scripts/test.sh installs it; the browser is Debian's chromium
import pytest
import viser  # noqa: F401  the viewer extra: without it (or playwright) these tests fail, never skip

import gs2m
from gs2m.cli import Exit, main
from gs2m.viewer import Viewer, load_scene, read_cameras, read_splats, splat_arrays

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "examples" / "sample"
FAST = ["--preset", "fast", "--iterations", "30", "--resolution", "64", "--no-glb", "--quiet"]
#: SwiftShader in headless chromium: WebGL 2 on the CPU (viser's splat renderer needs WebGL 2).
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
#: The screenshot's height, and the side of the square cut from its middle (the training cameras
#: are square; viser keeps the vertical field of view, so the middle square is the camera's image).
SIDE = 400
#: Silhouette agreement of the browser's splats with gs2m's own render from the same camera.
#: Measured 0.83 and 0.89 on the two views here: viser draws its splats with its own kernel
#: (fp16 covariances, no 0.3 px² blur, its own alpha cut) and both silhouettes are of a blurry
#: 30-iteration model; a wrong pose, axis or field of view gives < 0.5.
IOU_BOUND = 0.7
#: Iterations of the live run: long enough that a page loaded under load still sees it train.
LIVE_ITERATIONS = 120
#: A pixel belongs to the object where showing the Gaussians changes it by more than this (0–255).
DIFF = 25


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A finished cut-down run of the sample (the `gs2m` command in a process of its own)."""
    wd = tmp_path_factory.mktemp("viewer") / "sample_gs2m"
    done = subprocess.run([sys.executable, "-m", "gs2m.cli", "reconstruct", str(SAMPLE), "--workdir", str(wd), *FAST],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    return wd


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Debian's chromium is needed (apt-get install chromium; scripts/test.sh installs it)"
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _gs2m(*args: str):
    """`gs2m ARGS` running in a process of its own, ended (and its console kept) on exit."""
    proc = subprocess.Popen([sys.executable, "-m", "gs2m.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.console = proc.communicate(timeout=60)[0]  # type: ignore[attr-defined]


def _open(browser, port: int, proc: subprocess.Popen):
    """The viewer's page, once its panel is there."""
    page = browser.new_page(viewport={"width": 1400, "height": SIDE})
    deadline = time.monotonic() + 60
    while True:
        try:
            page.goto(f"http://127.0.0.1:{port}")
            break
        except playwright.Error:
            assert proc.poll() is None, "the viewer exited"
            assert time.monotonic() < deadline, "the viewer did not answer within 60 s"
            time.sleep(0.5)
    page.get_by_role("checkbox", name="Gaussians").wait_for(state="attached", timeout=60_000)
    return page


def _shot(page) -> np.ndarray:
    """The middle square of the page once two screenshots 0.5 s apart agree (the splats sorted)."""
    from PIL import Image

    last = None
    for _ in range(30):
        time.sleep(0.5)
        im = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), np.int16)
        if last is not None and np.array_equal(im, last):
            break
        last = im
    x0 = (im.shape[1] - SIDE) // 2
    return im[:, x0:x0 + SIDE]


def _check(page, label: str, on: bool) -> None:
    """Set a panel checkbox; a busy page (SwiftShader on loaded cores) may miss a click: retry."""
    box = page.get_by_role("checkbox", name=label, exact=True)
    for attempt in range(3):
        try:
            box.set_checked(on, force=True)
            return
        except playwright.Error:
            if attempt == 2:
                raise
            time.sleep(1.0)


def test_view_shows_the_gaussians_where_gs2m_renders_them(workdir, browser):
    port = _free_port()
    raw = read_splats(workdir / "splats.ply")
    cameras = read_cameras(workdir / "cameras")
    with _gs2m("view", str(workdir), "--port", str(port)) as proc:
        page = _open(browser, port, proc)
        _check(page, "Mesh", False)
        _check(page, "Cameras", False)
        for k in (0, 12):
            cam = cameras[k]
            page.get_by_role("combobox", name="Look through").click()
            page.get_by_role("option", name=cam.name).click()
            _check(page, "Gaussians", False)
            empty = _shot(page)
            _check(page, "Gaussians", True)
            shown = _shot(page)
            ours = np.abs(shown - empty).max(axis=-1) > DIFF
            c = cam.scaled(SIDE / cam.height)
            ref = gs2m.render(raw["means"], raw["quats"], np.exp(raw["log_scales"]), 1 / (1 + np.exp(-raw["logits"])),
                              splat_arrays(raw)["rgbs"], c.viewmat, c.K, c.width, c.height)["alpha"] > 0.5
            iou = (ours & ref).sum() / (ours | ref).sum()
            assert 0.2 < ref.mean() < 0.9  # the object, not an empty or a filled view
            assert iou > IOU_BOUND, f"{cam.name}: silhouette IoU {iou:.3f} against gs2m's render"
        page.get_by_text("depth", exact=True).wait_for(state="attached", timeout=30_000)  # its maps in the panel
    assert "gs2m: viewer at http://127.0.0.1" in proc.console and "ssh -L" in proc.console


def test_reconstruct_viewer_shows_the_training_and_changes_nothing(workdir, browser, tmp_path):
    """--viewer on a short run: the page's iteration counter moves, and the run's losses and
    Gaussians are bit-identical to the same run without the viewer (a browser was connected, so
    the Gaussians were read back while training)."""
    seen: list[int] = []
    runs = {}
    for name in ("viewer", "plain"):
        wd = tmp_path / name
        shutil.copytree(workdir, wd)  # SfM is reused; another iteration count is another training, so it re-runs
        args = ["reconstruct", str(SAMPLE), "--workdir", str(wd), *FAST, "--iterations", str(LIVE_ITERATIONS), "--log-json",
                str(wd / "log.jsonl")]
        if name == "viewer":
            port = _free_port()
            with _gs2m(*args, "--viewer", str(port)) as proc:
                page = _open(browser, port, proc)
                while proc.poll() is None:
                    m = re.search(rf"iteration (\d+) / {LIVE_ITERATIONS}", page.inner_text("body"))
                    if m and (not seen or seen[-1] != int(m[1])):
                        seen.append(int(m[1]))
                    time.sleep(0.2)
            assert proc.returncode == 0, proc.console
        else:
            done = subprocess.run([sys.executable, "-m", "gs2m.cli", *args], capture_output=True, text=True, timeout=900)
            assert done.returncode == 0, done.stdout + done.stderr
        losses = [e["loss"] for e in map(json.loads, (wd / "log.jsonl").read_text().splitlines())
                  if e.get("event") == "progress" and e.get("stage") == "train"]
        runs[name] = (losses, json.loads((wd / "checkpoints" / "history.json").read_text()),
                      (wd / "splats.ply").read_bytes())
    # The page connects while the run trains (chromium's start varies with the machine's load):
    # two values it showed are the counter moving.
    assert len(set(seen)) >= 2, f"the page's iteration counter did not move: {seen}"
    assert runs["viewer"][0] and runs["viewer"] == runs["plain"]


def test_trainer_gaussians_are_the_exported_splats_and_reading_changes_nothing(workdir, tmp_path):
    data = gs2m.load_dataset(workdir / "sfm" / "undistorted", downscale=4)
    config = gs2m.TrainConfig(init_points=500, materials=False).scaled(12)
    read, plain = gs2m.Trainer(data, config), gs2m.Trainer(data, config)
    for _ in range(12):  # densification runs at 10: the count changes
        g = read.gaussians()
        assert read.step() == plain.step()
        assert len(g["means"]) > 0
    read.export_splats(tmp_path / "splats.ply")
    g, f = read.gaussians(), read_splats(tmp_path / "splats.ply")
    assert g.keys() == f.keys() and all(np.array_equal(g[k], f[k]) for k in g)
    assert g["means"].shape == (read.num_gaussians, 3) and g["logits"].shape == (read.num_gaussians,)


def test_a_work_directorys_glb_is_shown_where_its_ply_and_gaussians_are(workdir, tmp_path):
    """write_glb turns the asset so that the capture's up is glTF's +Y; the viewer, with the
    cameras, turns it back into their frame (else the textured mesh floats beside the splats)."""
    import trimesh
    from gs2m.glb import prepare_mesh, up_direction, write_glb

    wd = tmp_path / "wd"
    shutil.copytree(workdir, wd, ignore=shutil.ignore_patterns("checkpoints", "maps"))
    ply = trimesh.load(wd / "mesh.ply", process=False)
    prepared = prepare_mesh(ply, max_faces=5000, texture_size=64)
    up = up_direction([c.viewmat for c in read_cameras(wd / "cameras")])
    assert abs(up[1]) < 0.9  # the SfM frame's up is not +Y: the turn is a real one
    write_glb(prepared, wd / "mesh.glb", np.full((64, 64, 3), 0.5), up=up)
    viewer = Viewer(port=_free_port())
    try:
        viewer.show(load_scene(wd))
        turn = viser.transforms.SO3(np.asarray(viewer._nodes["Mesh"][0].wxyz)).as_matrix()
    finally:
        viewer.close()
    asset = trimesh.load(wd / "mesh.glb", force="mesh", process=False)
    placed = asset.vertices @ turn.T
    np.testing.assert_allclose(placed.min(axis=0), prepared.vertices.min(axis=0), atol=1e-4)
    np.testing.assert_allclose(placed.max(axis=0), prepared.vertices.max(axis=0), atol=1e-4)


def test_view_opens_a_splat_file_and_a_mesh(workdir, tmp_path):
    import trimesh

    splats = load_scene(workdir / "splats.ply")
    assert splats.splats is not None and splats.mesh is None and splats.splats["covariances"].shape[1:] == (3, 3)
    trimesh.creation.box().export(tmp_path / "box.glb")
    assert load_scene(tmp_path / "box.glb").mesh == tmp_path / "box.glb"
    assert load_scene(workdir / "mesh.ply").splats is None  # a PLY without the splat properties is a mesh


def test_a_folder_without_results_says_what_is_missing_and_how_to_make_it(tmp_path, capsys):
    assert main(["view", str(tmp_path), "--port", str(_free_port())]) == Exit.INPUT
    err = capsys.readouterr().err
    assert "splats.ply" in err and "mesh.ply" in err and "gs2m reconstruct" in err


def test_a_port_in_use_says_so_and_suggests_another(workdir, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(workdir), "--port", str(port)]) == Exit.INPUT
        err = capsys.readouterr().err
        assert f"127.0.0.1:{port}" in err and "in use" in err and f"--port {port + 1}" in err
        with pytest.raises(gs2m.InputError, match="--viewer"):
            gs2m.reconstruct(SAMPLE, workdir=str(workdir), viewer=str(port), quiet=True)


def test_without_viser_the_command_says_which_extra_to_install(workdir, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "viser", None)  # import viser raises ImportError
    assert main(["view", str(workdir), "--port", str(_free_port())]) == Exit.MISSING_EXTRA
    assert "pip install 'gs2m[viewer]'" in capsys.readouterr().err
