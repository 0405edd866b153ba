"""`gs2m batch` on a local Ray instance: a bad object fails alone, a killed driver loses only the
work since the checkpoints, each object equals `gs2m reconstruct` of its input, catalogue files,
GPU pinning, and what happens without Ray.

Each object is a cut-down copy of the sample (12 of its 24 photos, 30 iterations at --resolution
48, no GLB): about 15 s on two CPU cores; the module took 96-112 s there.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _png import write_png

import gs2m
from gs2m.batch import Entry, Failure, ObjectResult, _collect, _read_json, _run_object, read_catalogue
from gs2m.cli import Exit, main

ray = pytest.importorskip("ray")

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sample"
#: The reconstruction of every object here (and of the reference run it is compared with).
RECONSTRUCT = ["--preset", "fast", "--iterations", "30", "--resolution", "48", "--checkpoint-every", "3", "--no-glb"]
#: The module's Ray instance has GPUs in name only (see `cluster`): the runs that train ask for none.
BATCH = [*RECONSTRUCT, "--gpus-per-object", "0", "--quiet"]
#: What a run writes that must be the same bits in every run of the same input and seed.
SAME_BITS = ("checkpoints/history.json", "splats.ply", "mesh.ply")


@pytest.fixture(scope="module")
def cluster():
    """One local Ray instance for the module, its address returned. Two CPUs, and two GPUs that
    are not there (Ray only counts them, handing them out by index), so the default
    --gpus-per-object and the GPU pinning show on a machine without a GPU."""
    ray.init(num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    """Every other photo of the sample: structure from motion registers all 12."""
    folder = tmp_path_factory.mktemp("photos") / "object"
    folder.mkdir()
    for f in sorted(SAMPLE.glob("*.png"))[::2]:
        shutil.copy(f, folder)
    return folder


@pytest.fixture(scope="module")
def reference(photos, tmp_path_factory) -> Path:
    """`gs2m reconstruct` of the photos with the objects' settings, in this process (lavapipe on
    every core, where each batch object has its own thread cap): its work directory."""
    workdir = tmp_path_factory.mktemp("reference") / "work"
    assert main(["reconstruct", str(photos), "--workdir", str(workdir), *RECONSTRUCT, "--quiet"]) == 0
    return workdir


def _noise(folder: Path) -> Path:
    """Three photos of noise: structure from motion registers none of them."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png", "c.png"):
        write_png(folder / name, rng.integers(0, 256, (96, 96, 3), dtype=np.uint8))
    return folder


def _state(out: Path, name: str) -> dict:
    return json.loads((out / name / "batch.json").read_text())


def _assert_same_bits(workdir: Path, reference: Path) -> None:
    for name in SAME_BITS:
        assert (workdir / name).read_bytes() == (reference / name).read_bytes(), name


@pytest.fixture(scope="module")
def three(cluster, photos, tmp_path_factory) -> tuple[Path, Path, int]:
    """A CSV catalogue of two good objects and one of noise, run once: (catalogue, out, exit code)."""
    tmp = tmp_path_factory.mktemp("three")
    _noise(tmp / "noise")
    catalogue = tmp / "objects.csv"
    catalogue.write_text(f"name,input,iterations\n# the noise has an option of its own\nmug,{photos},\n"
                         f"vase,{photos},\nnoise,noise,20\n")
    out = tmp / "out"
    return catalogue, out, main(["batch", str(catalogue), "--out", str(out), *BATCH])


def test_a_bad_object_fails_alone_with_its_error_in_the_summary(three):
    catalogue, out, code = three
    assert code == Exit.SOME_FAILED == 6
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["name"]: r for r in summary["objects"]}
    assert [r["name"] for r in summary["objects"]] == ["mug", "vase", "noise"]  # the catalogue's order
    for name in ("mug", "vase"):
        row = rows[name]
        assert row["status"] == "finished" and row["error"] is None, row
        assert (row["registered"], row["images"]) == (12, 12) and row["gaussians"] > 0 and row["faces"] > 1000
        assert row["psnr"] > 5 and row["seconds"] > 0 and row["report"] == f"{name}/report.md"
        assert (out / name / "mesh.ply").is_file() and (out / name / "splats.ply").is_file()
    noise = rows["noise"]
    assert noise["status"] == "failed" and noise["kind"] == "INPUT" and not (out / "noise" / "mesh.ply").exists()
    assert noise["error"].startswith("SfmError: ") and "structure from motion registered no images" in noise["error"]
    assert (out / "noise" / "sfm" / "colmap.log").is_file()  # kept for the user to look at
    assert summary["totals"] == {"objects": 3, "finished": 2, "failed": 1, "pending": 0, "skipped": 0,
                                 "seconds": pytest.approx(sum(r["seconds"] for r in rows.values())),
                                 "faces": rows["mug"]["faces"] + rows["vase"]["faces"],
                                 "gaussians": rows["mug"]["gaussians"] + rows["vase"]["gaussians"]}
    md = (out / "summary.md").read_text()
    assert "| [mug](mug/report.md) | finished | 12/12 |" in md and "2 finished, 1 failed" in md
    assert "| failed |" in md and "SfmError: " in md
    assert _state(out, "noise")["status"] == "failed" and _state(out, "mug")["threads"] == "1"


def test_each_object_equals_gs2m_reconstruct_of_its_input(three, reference):
    """Same input, seed and settings: the same losses, Gaussians and mesh, bit for bit, although
    the batch ran two objects at once with one thread each."""
    catalogue, out, code = three
    assert code == Exit.SOME_FAILED
    for name in ("mug", "vase"):
        _assert_same_bits(out / name, reference)


def test_a_rerun_skips_every_object_and_retries_failed_ones_only_when_asked(three, photos):
    catalogue, out, code = three
    mtime = (out / "mug" / "mesh.ply").stat().st_mtime_ns
    items = gs2m.batch(catalogue, out, quiet=True, gpus_per_object=0, preset="fast", iterations=30, resolution=48,
                       checkpoint_every=3, glb=False)
    assert [type(i) for i in items] == [ObjectResult, ObjectResult, Failure] and all(i.earlier for i in items)
    assert items[0].report["status"] == "finished" and items[0].mesh_path == out / "mug" / "mesh.ply"
    assert (out / "mug" / "mesh.ply").stat().st_mtime_ns == mtime
    assert "finished earlier" in (out / "summary.md").read_text()
    again = gs2m.batch(catalogue, out, quiet=True, gpus_per_object=0, retry_failed=True, preset="fast", iterations=30,
                       resolution=48, checkpoint_every=3, glb=False)
    assert [i.earlier for i in again] == [True, True, False]  # the noise ran again, and failed again
    assert isinstance(again[2], Failure) and again[2].kind == "INPUT"


def test_a_killed_driver_loses_only_the_work_since_the_checkpoints(cluster, photos, reference, tmp_path):
    """One object at a time; SIGKILL the driver while the second one trains; the re-run skips the
    first and resumes the second from its checkpoint, to the same bits as an uninterrupted run."""
    catalogue = tmp_path / "catalogue"
    for name in ("first", "second"):
        shutil.copytree(photos, catalogue / name)
    out = tmp_path / "out"
    args = ["batch", str(catalogue), "--out", str(out), *BATCH, "--cpus-per-object", "2", "--address", cluster]
    driver = subprocess.Popen([sys.executable, "-m", "gs2m.cli", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    names = ("first", "second")
    deadline = time.monotonic() + 300
    while True:  # until one object has finished and the other has trained up to a checkpoint
        assert driver.poll() is None and time.monotonic() < deadline, driver.communicate()[0]
        status = {n: _read_json(out / n / "batch.json").get("status") for n in names}
        done = [n for n in names if status[n] == "finished"]
        training = [n for n in names if status[n] == "running" and (out / n / "checkpoints" / "train.ckpt").is_file()]
        if done and training:
            break
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    (first,), (second,) = done, training
    pid = _state(out, second)["pid"]
    while _alive(pid):  # Ray ends the tasks of a driver that died
        assert time.monotonic() < deadline, f"the worker {pid} of the killed driver still runs"
        time.sleep(0.1)
    assert _state(out, second)["status"] == "running" and not (out / second / "mesh.ply").exists()

    assert main(args) == Exit.DONE
    assert _state(out, first)["status"] == _state(out, second)["status"] == "finished"
    rows = {r["name"]: r for r in json.loads((out / "summary.json").read_text())["objects"]}
    assert rows[first]["status"] == "finished earlier" and rows[second]["status"] == "finished"
    notes = {s["name"]: s["note"] for s in json.loads((out / second / "report.json").read_text())["stages"]}
    assert notes["sfm"].startswith("skipped")
    resumed = re.fullmatch(r"resumed at iteration (\d+)", notes["train"])
    assert resumed and 3 <= int(resumed[1]) < 30, notes["train"]
    for name in names:
        _assert_same_bits(out / name, reference)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_each_object_computes_on_the_gpu_ray_gave_it(cluster, photos, tmp_path):
    """Two objects at once, one GPU each by default: adapters gpu:0 and gpu:1, never the same. The
    module's GPUs exist only for Ray, so on a machine without them both fail, alone, at the adapter."""
    for name in ("a", "b"):
        shutil.copytree(photos, tmp_path / "catalogue" / name)
    items = gs2m.batch(tmp_path / "catalogue", tmp_path / "out", quiet=True, preset="fast", iterations=3)
    adapters = sorted(_state(tmp_path / "out", name)["adapter"] for name in ("a", "b"))
    assert adapters == ["gpu:0", "gpu:1"]
    for item in items:
        if isinstance(item, Failure):
            assert item.kind == "ADAPTER" and "gpu:" in item.error and "PCI bus order" in item.error, item


def test_a_task_that_does_not_see_the_drivers_out_names_the_shared_filesystem(cluster, tmp_path):
    """What a node that mounts --out elsewhere sees: not the driver's marker file."""
    task = ray.remote(num_cpus=1, num_gpus=0)(_run_object)
    item = ray.get(task.remote("x", str(tmp_path), str(tmp_path / "out"), {}, "key", "the driver's token"))
    assert isinstance(item, Failure) and item.kind == "INPUT" and "shared filesystem" in item.error


def test_a_worker_that_keeps_dying_is_a_crashed_failure(cluster, tmp_path):
    """What the driver records once Ray has retried a task whose worker process died, and given up."""
    @ray.remote(num_cpus=1, max_retries=1)
    def dies() -> None:
        os._exit(1)

    (tmp_path / "out" / "x").mkdir(parents=True)
    results: dict = {}
    _collect(ray, {dies.remote(): (Entry("x", tmp_path / "x"), "key")}, results, [Entry("x", tmp_path)],
             tmp_path / "out", quiet=True)
    assert results["x"].kind == "CRASHED" and "WorkerCrashedError" in results["x"].error
    assert _state(tmp_path / "out", "x")["status"] == "failed"  # a re-run retries it only with --retry-failed
    assert "| x | failed |" in (tmp_path / "out" / "summary.md").read_text()


def test_without_ray_batch_says_how_to_install_it(tmp_path):
    (tmp_path / "catalogue" / "a").mkdir(parents=True)
    code = ("import sys, gs2m, gs2m.cli; gs2m.cli.build_parser(); assert 'ray' not in sys.modules\n"
            "sys.modules['ray'] = None  # what `import ray` does without Ray\n"
            f"sys.exit(gs2m.cli.main(['batch', {str(tmp_path / 'catalogue')!r}, '--out', {str(tmp_path / 'out')!r}]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == Exit.MISSING_EXTRA == 7, done.stderr
    assert "pip install 'gs2m[batch]'" in done.stderr


# --------------------------------------------------------------------------- catalogues (no Ray needed)


def test_a_toml_catalogue_lists_objects_with_their_own_options(tmp_path):
    (tmp_path / "lists").mkdir()
    path = tmp_path / "lists" / "objects.toml"
    path.write_text('[[object]]\nname = "mug"\ninput = "../photos/mug"\niterations = 2000\ntrain = {lr_means = 1e-4}\n\n'
                    '[[object]]\nname = "vase"\ninput = "/data/vase"\nmax-gaussians = 50000\n')
    mug, vase = read_catalogue(path)
    assert (mug.name, mug.input, mug.options) == ("mug", tmp_path / "lists" / ".." / "photos" / "mug",
                                                  {"iterations": 2000, "train": {"lr_means": 1e-4}})
    assert (vase.input, vase.options) == (Path("/data/vase"), {"max_gaussians": 50000})


def test_a_csv_catalogue_types_its_option_columns(tmp_path):
    path = tmp_path / "objects.csv"
    path.write_text("name,input,preset,max-gaussians,materials,voxel_size\n"
                    "mug,photos/mug,quality,50000,no,0.01\n\nvase,photos/vase,,,,\n")
    mug, vase = read_catalogue(path)
    assert mug.options == {"preset": "quality", "max_gaussians": 50000, "materials": False, "voxel_size": 0.01}
    assert vase.options == {} and vase.input == tmp_path / "photos" / "vase"


@pytest.mark.parametrize("text, needle", [
    ("input,name\na,b\n", "the header must start with name,input"),
    ("name,input,iteration\na,b,3\n", "option 'iteration': not a reconstruct option"),
    ("name,input,workdir\na,b,c\n", "option 'workdir': gs2m batch sets it"),
    ("name,input,iterations\na,b,many\n", "line 2: iterations = 'many' is not an int"),
    ("name,input\nmug,a\nMug,b\n", "object names 'mug' and 'Mug' clash"),
    ("name,input\n../up,a\n", "must be a plain folder name"),
    ("name,input\n", "lists no objects"),
])
def test_a_bad_catalogue_is_refused_before_anything_runs(tmp_path, capsys, text, needle):
    (tmp_path / "objects.csv").write_text(text)
    assert main(["batch", str(tmp_path / "objects.csv"), "--out", str(tmp_path / "out")]) == Exit.INPUT
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_bad_batch_arguments_are_refused(tmp_path, capsys):
    (tmp_path / "catalogue" / "a").mkdir(parents=True)
    for args, needle in [([str(tmp_path / "none"), "--out", str(tmp_path / "out")], "does not exist"),
                         ([str(tmp_path / "catalogue"), "--out", str(tmp_path / "catalogue" / "out")], "inside the catalogue"),
                         ([str(tmp_path / "catalogue"), "--out", str(tmp_path / "out"), "--cpus-per-object", "0"], "> 0"),
                         ([str(tmp_path / "catalogue"), "--out", str(tmp_path / "out"), "--lambda-ref", "5"],
                          "object a: --lambda-ref must be")]:
        assert main(["batch", *args]) == Exit.INPUT
        assert needle in capsys.readouterr().err
    with pytest.raises(gs2m.InputError, match="set by gs2m batch"):
        gs2m.batch(tmp_path / "catalogue", tmp_path / "out", resume=True)
