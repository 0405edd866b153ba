"""Photos (or a posed dataset) to a mesh in one call: ``gs2m.reconstruct`` and its stages.

Stages, each timed and reported: **sfm** (structure from motion with pycolmap on a photo folder;
``load`` for a COLMAP / NeRF / DTU dataset) → **train** (Gaussian splatting) → **evaluate**
(only for a NeRF-synthetic dataset with ``transforms_test.json``: PSNR/SSIM of the held-out views,
``report.json`` key ``evaluation``) → **extract** (render every training view's depth and colour,
TSDF fusion, marching cubes) → **export** (splats, cameras, preview, report). The work directory
keeps everything::

    WORKDIR/
      config.toml          the resolved options (re-run with --config WORKDIR/config.toml)
      state.json           which stages finished with which settings (a re-run skips them)
      sfm/                 pycolmap database, sparse models, undistorted workspace, masks
      checkpoints/         train.ckpt (parameters + Adam moments) and the loss history
      cameras/             the cameras used, as a COLMAP text model (PINHOLE)
      maps/<view>/         render.png, depth.png, normal.png per training view (with materials
                           also albedo, roughness, metallic, diffuse, specular)
      mesh.ply splats.ply  the mesh (vertex colours) and the Gaussians (INRIA layout)
      envmap.png           the learned environment light, equirectangular (with materials)
      report.md report.json loss.png preview.png

The mesh is in the frame of the cameras: the SfM frame for a photo folder (arbitrary scale and
orientation), the dataset's world frame otherwise.

The stages are public (:func:`prepare_inputs`, :func:`train_stage`, :func:`extract_stage`,
:func:`export_stage`) for scripts that want to stop, inspect or replace one of them. They live in
modules of their own — :mod:`gs2m.options` (options, presets, ``config.toml``), :mod:`gs2m.inputs`,
:mod:`gs2m.memory`, :mod:`gs2m.train_stage`, :mod:`gs2m.extract_stage`, :mod:`gs2m.export_stage`,
:mod:`gs2m.workdir` (state, atomic writes) and :mod:`gs2m.progress` — and are re-exported here.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ._core import __version__
from .cameras import Camera
from .devices import adapter_info
from .errors import InputError
from .export_stage import export_stage, write_cameras
from .extract_stage import extract_stage
from .inputs import Inputs, check_photos, detect_input, load_test_split, prepare_inputs, reload_sfm
from .memory import estimate_memory, fit_memory, peak_rss_mib
from .mesh import MASKED_MIN_FACES, SURFACE_OPACITY
from .metrics import evaluate_views
from .options import (
    PRESETS,
    ReconstructOptions,
    load_config,
    preset_value,
    resolve_options,
    train_config,
    write_config,
)
from .progress import Run
from .report import write_report
from .train_stage import train_stage
from .training import TrainConfig, Trainer
from .workdir import fingerprint, output_paths, read_state, write_state

__all__ = [
    "PRESETS",
    "ReconstructOptions",
    "Inputs",
    "Result",
    "reconstruct",
    "prepare_inputs",
    "train_stage",
    "extract_stage",
    "export_stage",
    "estimate_memory",
    "load_config",
    "write_config",
    "write_cameras",
]


@dataclass
class Result:
    """What :func:`reconstruct` returns.

    Attributes:
        mesh: the mesh (``trimesh.Trimesh`` with vertex colours), in the cameras' frame.
        cameras: the cameras used (:class:`gs2m.Camera`, OpenCV axes), one per training view.
        trainer: the trained :class:`gs2m.Trainer` (render new views, export splats).
        report: the content of ``report.json``.
        workdir: the work directory.
        mesh_path: where the mesh was written (``out``, else ``workdir/mesh.ply``).
        inputs: the :class:`Inputs` (dataset, registered and rejected images).
    """

    mesh: Any
    cameras: list[Camera]
    trainer: Trainer
    report: dict
    workdir: Path
    mesh_path: Path
    inputs: Inputs


def reconstruct(input: Union[str, Path], out: Optional[Union[str, Path]] = None, **options: Any) -> Result:
    """Photos (or a posed dataset) in, a coloured triangle mesh out: sfm → train → extract → export.

    Args:
        input: a folder of photos (structure from motion runs on it), a COLMAP workspace, a folder
            with NeRF ``transforms*.json`` or an IDR/DTU ``cameras_sphere.npz`` folder.
        out: where the mesh goes (a ``.ply`` path or a folder); None keeps it in the work directory.
        **options: any field of :class:`ReconstructOptions` (``preset="fast"``, ``iterations=...``,
            ``resolution=...``, ``max_gaussians=...``, ``masks=...``, ``voxel_size=...``,
            ``seed=...``, ``adapter=...``, ``workdir=...``, ``resume=True``, ``quiet=True``,
            ``log_json=...``, ``train={...}`` TrainConfig overrides).

    Returns:
        :class:`Result` with ``.mesh``, ``.cameras``, ``.trainer`` and ``.report``.

    Raises:
        InputError: bad input (missing/empty folder, too few, unreadable or mixed-size photos,
            bad dataset files, unwritable output, NaN loss); nothing is left at ``out``.
        SfmError: structure from motion registered too few images (named in the message).
        AdapterError: no GPU adapter (the message says how to install lavapipe).
        GpuMemoryError: the scene would not fit the adapter (the message names the option to lower).
        KeyboardInterrupt: after writing a checkpoint (continue with ``resume=True``).

    Example:
        >>> result = gs2m.reconstruct("examples/sample", "sample_mesh.ply", preset="fast")  # doctest: +SKIP
        >>> result.mesh.is_watertight, result.report["training"]["num_gaussians"]  # doctest: +SKIP
    """
    opts = resolve_options(options)
    run = Run(opts.quiet, opts.log_json)
    try:
        return _reconstruct(Path(input), out, opts, run)
    finally:
        run.close()


def _reconstruct(input_path: Path, out: Optional[Union[str, Path]], opts: ReconstructOptions, run: Run) -> Result:
    kind = detect_input(input_path, opts.input_format)
    mesh_path, workdir = output_paths(input_path, out, opts.workdir)
    adapter = adapter_info(opts.adapter)  # AdapterError before anything is written
    if kind == "images":
        check_photos(input_path, opts.masks)  # bad photos are refused before the work directory exists
    viewer = _open_viewer(opts.viewer) if opts.viewer else None  # so is a viewer port in use
    created = not workdir.exists()
    workdir.mkdir(parents=True, exist_ok=True)
    state = read_state(workdir)
    report: dict = {
        "status": "running",
        "gs2m_version": __version__,
        "command": " ".join(sys.argv) if sys.argv and sys.argv[0].endswith("gs2m") else None,
        "adapter": {k: adapter.get(k) for k in ("name", "backend", "device_type", "driver")},
        "load_average": " / ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "config": {k: v for k, v in dataclasses.asdict(opts).items() if k not in ("quiet", "verbose", "log_json")},
    }
    run.event("start", input=str(input_path), input_kind=kind, workdir=str(workdir), adapter=report["adapter"])
    write_config(workdir / "config.toml", opts)
    trained = False
    try:
        inputs_key = fingerprint({"input": str(input_path.resolve()), "kind": kind, "masks": opts.masks,
                                  "resolution": preset_value(opts, "resolution"),
                                  "matcher": opts.matcher, "min_registered": opts.min_registered,
                                  "seed": opts.seed, "sfm_threads": opts.sfm_threads})
        with run.stage("sfm" if kind == "images" else "load") as rec:
            sfm_done = state.get("inputs", {}).get("key") == inputs_key and (workdir / "sfm" / "undistorted").is_dir()
            if kind == "images" and sfm_done:
                inputs = reload_sfm(input_path, workdir, state["inputs"], run.notice)
                rec["note"] = "skipped: SfM finished in a previous run"
            else:
                inputs = prepare_inputs(input_path, workdir, opts, kind=kind, notice=run.notice)
            state["inputs"] = {"key": inputs_key, "registered": inputs.registered, "rejected": inputs.rejected,
                               "names": inputs.names, "downscale": inputs.downscale, "masks": inputs.masks}
            write_state(workdir, state)
            if not rec["note"]:
                rec["note"] = (f"{len(inputs.registered)}/{len(inputs.names)} images registered" if kind == "images"
                               else f"{len(inputs.registered)} views ({kind})")
        data = inputs.dataset
        cap = fit_memory(data, opts, adapter, run.notice)
        config = train_config(opts, cap)
        live = _live_view(viewer, data, config.iterations) if viewer is not None else None
        write_config(workdir / "config.toml", opts, config)
        est = estimate_memory(data, cap)
        c0 = data.cameras[0]
        report["inputs"] = {
            "path": str(input_path), "format": kind, "num_images": len(inputs.names), "registered": inputs.registered,
            "rejected": inputs.rejected,
            "registered_percent": 100.0 * len(inputs.registered) / len(inputs.names) if kind == "images" else None,
            "width": c0.width, "height": c0.height, "downscale": inputs.downscale, "masks": inputs.masks,
            "num_points": 0 if data.points is None else int(len(data.points)),
        }
        with run.stage("train") as rec:
            t0 = time.perf_counter()
            trained = True
            trainer, history, note = train_stage(inputs, workdir, config, adapter=opts.adapter, resume=opts.resume,
                                                 checkpoint_every=opts.checkpoint_every, run=run, state=state,
                                                 callback=None if live is None else live.update)
            if live is not None:
                live.done(trainer, f"Extracting the mesh; when the run ends, look at the result with: gs2m view {workdir}")
            done_here = len([h for h in history if not note.startswith("skipped")])
            rec["note"] = note or f"{config.iterations} iterations, {trainer.num_gaussians:,} Gaussians"
            train_seconds = time.perf_counter() - t0
        _evaluate_held_out(trainer, inputs, note, run, state, workdir, report)
        # The value used, not the option: a changed default re-extracts.
        surface_opacity = SURFACE_OPACITY if opts.surface_opacity is None else opts.surface_opacity
        extract_key = fingerprint({"train": state["train"]["key"], "voxel_size": opts.voxel_size,
                                   "surface_opacity": surface_opacity, "keep": MASKED_MIN_FACES, "glb": opts.glb})
        with run.stage("extract") as rec:
            prev = state.get("extract", {})
            outputs_there = (workdir / "mesh.ply").is_file() and (not opts.glb or (workdir / "mesh.glb").is_file())
            if prev.get("key") == extract_key and outputs_there and note.startswith("skipped"):
                import trimesh

                mesh = trimesh.load(workdir / "mesh.ply", process=False)
                info = prev["info"]
                mesh.metadata["gs2m"] = {"stats": info.get("stats", {})}
                rec["note"] = "skipped: mesh extracted in a previous run"
            else:
                mesh, info = extract_stage(trainer, inputs, workdir, voxel_size=opts.voxel_size, adapter=opts.adapter,
                                           run=run, glb=opts.glb, surface_opacity=surface_opacity)
                state["extract"] = {"key": extract_key, "info": info}
                write_state(workdir, state)
                rec["note"] = f"{len(mesh.faces):,} faces, {'watertight' if mesh.is_watertight else 'not watertight'}"
        with run.stage("export") as rec:
            outputs = export_stage(trainer, inputs, workdir, history, mesh_path)
            rec["note"] = "splats, cameras, maps, report"
        report["training"] = _training_summary(trainer, config, cap, history, train_seconds, done_here, info, opts)
        report["mesh"] = _mesh_summary(mesh, info, mesh_path or workdir / "mesh.ply")
        report["preview"] = info.get("preview")
        report["outputs"] = outputs
        report["status"] = "finished"
        _finish_report(report, run, est)
        write_report(workdir, report)
        _summary(report, run)
        return Result(mesh, list(data.cameras), trainer, report, workdir, Path(mesh_path or workdir / "mesh.ply"), inputs)
    except BaseException as err:
        if created and not trained:  # nothing worth keeping: leave no partial output
            shutil.rmtree(workdir, ignore_errors=True)
        elif workdir.is_dir():
            report["status"] = "interrupted" if isinstance(err, KeyboardInterrupt) else "failed"
            report["error"] = "interrupted (Ctrl-C); continue with --resume" if isinstance(err, KeyboardInterrupt) else f"{type(err).__name__}: {err}"
            _finish_report(report, run, None)
            write_report(workdir, report)
        run.event("error", error=type(err).__name__, message=str(err))
        raise
    finally:
        if viewer is not None:
            viewer.close()


def _open_viewer(address: str) -> Any:
    """The live viewer's server (``--viewer [HOST:]PORT``), its address printed."""
    from .viewer import Viewer, address_lines, parse_address

    host, port = parse_address(address)
    viewer = Viewer(host, port, flag="--viewer")
    print(address_lines(host, port), file=sys.stderr, flush=True)
    return viewer


def _live_view(viewer: Any, data: Any, iterations: int) -> Any:
    """The training's view in ``viewer``: the cameras with their photos, then the Gaussians as they train."""
    from .viewer import LiveView

    photos = [np.clip(np.asarray(im) * 255 + 0.5, 0, 255).astype(np.uint8) for im in data.images]
    viewer.set_cameras(list(data.cameras), photos)
    return LiveView(viewer, iterations)


def _evaluate_held_out(trainer: Trainer, inputs: Inputs, train_note: str, run: Run, state: dict, workdir: Path,
                      report: dict) -> None:
    """``report["evaluation"]``: PSNR/SSIM on the dataset's test split, when it has one (NeRF-synthetic).

    Measured once training has finished; a re-run that skipped training reuses the stored result.
    A test split that cannot be loaded is a notice, not a failure: the reconstruction does not need it.
    """
    try:
        test = load_test_split(inputs)
    except InputError as err:
        run.notice(f"held-out evaluation skipped: {err}")
        return
    if test is None:
        return
    with run.stage("evaluate") as rec:
        prev = state.get("evaluation", {})
        if prev.get("key") == state["train"]["key"] and train_note.startswith("skipped"):
            result = prev["result"]
            rec["note"] = "skipped: measured in a previous run"
        else:
            result = {"split": "test", **evaluate_views(trainer, test)}
            state["evaluation"] = {"key": state["train"]["key"], "result": result}
            write_state(workdir, state)
            rec["note"] = f"held-out PSNR {result['psnr']:.2f} dB, SSIM {result['ssim']:.3f} ({result['num_views']} test views)"
    report["evaluation"] = result


# --------------------------------------------------------------------------- report.json content


def _training_summary(trainer: Trainer, config: TrainConfig, cap: int, history: list[list[float]], seconds: float,
                      done_here: int, info: dict, opts: ReconstructOptions) -> dict:
    """``report["training"]``: the run, its loss curve in numbers, the train-view PSNR."""
    h = np.asarray(history, np.float64) if history else np.zeros((0, 3))
    return {
        "iterations": trainer.iteration, "seed": config.seed, "num_gaussians": trainer.num_gaussians,
        "max_gaussians": cap, "seconds": round(seconds, 2),
        "iterations_per_second": done_here / seconds if done_here and seconds > 0 else 0.0,
        "loss_first": float(h[0, 1]) if len(h) else None, "loss_last": float(h[-1, 1]) if len(h) else None,
        "loss_min": float(h[:, 1].min()) if len(h) else None, "loss_max": float(h[:, 1].max()) if len(h) else None,
        "gaussians_first": int(h[0, 2]) if len(h) else None, "gaussians_min": int(h[:, 2].min()) if len(h) else None,
        "gaussians_max": int(h[:, 2].max()) if len(h) else None, "curve_from": int(h[0, 0]) if len(h) else None,
        "loss_plot": "loss.png" if len(h) >= 2 else None, "psnr_train": info.get("psnr_train"),
        "materials": f"on (λ_ref {config.lambda_ref:g}, from iteration {config.material_from_iter})" if config.materials else "off",
        "config": dataclasses.asdict(config),
    }


def _mesh_summary(mesh: Any, info: dict, path: Path) -> dict:
    stats = info.get("stats", {})
    return {
        "path": str(path),
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "watertight": bool(mesh.is_watertight),
        "components": stats.get("components", stats.get("components_kept")),
        "boundary_edges": stats.get("boundary_edges"),
        "bounds": np.round(mesh.bounds, 4).tolist() if len(mesh.vertices) else None,
        "voxel_size": stats.get("voxel_size"),
        "truncation": stats.get("truncation"),
        "depth_max": stats.get("depth_max"),
        "free_space": info.get("free_space"),
        "surface_opacity": info.get("surface_opacity"),
        "glb": info.get("glb"),
        "stats": stats,
    }


def _finish_report(report: dict, run: Run, est: Optional[dict]) -> None:
    report["stages"] = run.stages
    report["total_seconds"] = round(time.perf_counter() - run.start, 2)
    report["notices"] = run.notices
    peak = peak_rss_mib()
    mem: dict[str, Any] = {"peak_rss_mib": None if peak is None else round(peak, 1)}
    if est is not None:
        mem["estimated_gpu_mib"] = round(est["total_bytes"] / (1 << 20), 1)
        mem["estimate"] = "max_gaussians x %d B + images + per-view scratch" % est["gaussian_bytes"]
    report["memory"] = mem


def _summary(report: dict, run: Run) -> None:
    run.event("summary", report={k: report.get(k) for k in ("status", "stages", "total_seconds", "mesh", "memory")})
    if run.quiet:
        return
    t, m, i = report["training"], report["mesh"], report["inputs"]
    stages = ", ".join(f"{s['name']} {s['seconds']:.1f} s" for s in report["stages"])
    e = report.get("evaluation")
    held_out = f"  held-out: PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.3f} on {e['num_views']} test views\n" if e else ""
    print(f"gs2m: done in {report['total_seconds']:.1f} s ({stages})\n"
          f"  images: {len(i['registered'])}/{i['num_images']} used at {i['width']}x{i['height']}"
          f"{'; rejected: ' + ', '.join(i['rejected']) if i['rejected'] else ''}\n"
          f"  training: {t['iterations']} iterations, {t['num_gaussians']:,} Gaussians, train-view PSNR "
          f"{t['psnr_train']:.2f} dB\n{held_out}"
          f"  mesh: {m['vertices']:,} vertices, {m['faces']:,} faces, "
          f"{'watertight' if m['watertight'] else 'not watertight'} -> {m['path']}\n"
          f"  report: {report['outputs']['report']}", flush=True)
