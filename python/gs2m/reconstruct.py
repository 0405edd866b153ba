"""Photos (or a posed dataset) to a mesh in one call: ``gs2m.reconstruct`` and its stages.

Stages, each timed and reported: **sfm** (structure from motion with pycolmap on a photo folder;
``load`` for a COLMAP / NeRF / DTU dataset) → **train** (Gaussian splatting) → **extract**
(render every training view's depth and colour, TSDF fusion, marching cubes) → **export**
(splats, cameras, preview, report). The work directory keeps everything::

    WORKDIR/
      config.toml          the resolved options (re-run with --config WORKDIR/config.toml)
      state.json           which stages finished with which settings (a re-run skips them)
      sfm/                 pycolmap database, sparse models, undistorted workspace, masks
      checkpoints/         train.ckpt (parameters + Adam moments) and the loss history
      cameras/             the cameras used, as a COLMAP text model (PINHOLE)
      maps/<view>/         render.png, depth.png, normal.png per training view
      mesh.ply splats.ply  the mesh (vertex colours) and the Gaussians (INRIA layout)
      report.md report.json loss.png preview.png

The mesh is in the frame of the cameras: the SfM frame for a photo folder (arbitrary scale and
orientation), the dataset's world frame otherwise.

The stages are public (:func:`prepare_inputs`, :func:`train_stage`, :func:`extract_stage`,
:func:`export_stage`) for scripts that want to stop, inspect or replace one of them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import resource
import shutil
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Union

import numpy as np

from .cameras import Camera
from .datasets import Dataset, detect_format, load_dataset
from .errors import GpuMemoryError, InputError, SfmError
from .training import TrainConfig, Trainer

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
]

logger = logging.getLogger("gs2m")

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_FORMATS = ("auto", "images", "colmap", "nerf", "dtu")
_MIN_IMAGES = 3
#: Bytes per Gaussian on the device: 59 raw parameters with gradient and two Adam moments, the
#: activated copies the renderer reads, densification statistics and projection / sorting scratch.
_BYTES_PER_GAUSSIAN = 59 * 4 * 4 + 52 * 4 + 16 + 256
#: The largest per-Gaussian buffer: the activated colours, 16 SH coefficients × 3 floats.
_LARGEST_PER_GAUSSIAN = 48 * 4
_BYTES_PER_PIXEL_SCRATCH = 24 * 4

#: Named presets: iterations, working resolution (long side), Gaussian cap, initial points;
#: ``train`` holds TrainConfig fields set after the schedule is scaled to ``iterations``: short runs
#: densify and trim less often and never reset opacities (a reset every few iterations undoes them).
PRESETS: dict[str, dict[str, Any]] = {
    "fast": {"iterations": 150, "resolution": 128, "max_gaussians": 100_000, "init_points": 20_000,
             "train": {"densify_every": 25, "trim_every": 100, "opacity_reset_every": 0, "sh_up_every": 50}},
    "default": {"iterations": 7_000, "resolution": 1600, "max_gaussians": 1_000_000, "init_points": 100_000, "train": {}},
    "quality": {"iterations": 30_000, "resolution": 1600, "max_gaussians": 2_000_000, "init_points": 100_000, "train": {}},
}
#: Runs shorter than this (any preset) get the short-run schedule of ``fast``.
_SHORT_RUN = 3000
#: With masks the silhouettes carve free space, so every component of at least this many faces is
#: kept (a scene is often several objects); without masks only the largest one (floaters).
_MASKED_MIN_FACES = 500


@dataclass
class ReconstructOptions:
    """Every option of :func:`reconstruct` (the CLI flags have the same names with dashes).

    ``None`` means "take the preset's value" (or an automatic choice, reported in the log).
    """

    preset: str = "default"
    """``fast`` (a quick look, minutes on a CPU), ``default`` or ``quality``."""
    input_format: str = "auto"
    """``auto``, ``images`` (a photo folder → SfM), ``colmap``, ``nerf`` or ``dtu``."""
    iterations: Optional[int] = None
    """Training iterations in total (also when resuming); default from the preset."""
    resolution: Optional[int] = None
    """Long side of the working images in pixels; larger photos are downscaled by an integer
    factor (with a notice). 0 keeps the full size. Default from the preset (1600)."""
    max_gaussians: Optional[int] = None
    """Cap on the number of Gaussians; default from the preset, lowered to what the adapter's
    buffers hold."""
    masks: Optional[str] = None
    """Folder of masks named ``<image stem>.png`` (white = object); default: the images' alpha."""
    voxel_size: Optional[float] = None
    """TSDF voxel edge in scene units; default the mesh volume's longest side / 512."""
    materials: bool = False
    """Material estimation (GS-2M albedo/roughness). Not implemented yet: recorded and ignored."""
    lambda_ref: Optional[float] = None
    """Weight of the reflection term of the material stage. Not implemented yet: recorded, ignored."""
    seed: int = 0
    """Seed of the training (initialisation, view order, densification)."""
    adapter: Optional[str] = None
    """``auto``, ``cpu`` or part of an adapter name; default ``$GS2M_ADAPTER`` or auto."""
    workdir: Optional[str] = None
    """The work directory; default next to ``out`` (``<out stem>_gs2m/``) or ``./<input>_gs2m/``."""
    resume: bool = False
    """Continue an interrupted training from its checkpoint."""
    checkpoint_every: Optional[int] = None
    """Iterations between checkpoints; default a tenth of the run (at least 50)."""
    matcher: str = "auto"
    """SfM matching: ``auto``, ``exhaustive`` or ``sequential`` (video frames)."""
    min_registered: int = _MIN_IMAGES
    """Fewest images SfM must register to go on."""
    quiet: bool = False
    """No progress bars, notices or summary (errors are still printed)."""
    log_json: Optional[str] = None
    """Write machine-readable events, one JSON object a line, to this file (``-``: stdout)."""
    train: dict = field(default_factory=dict)
    """Overrides of :class:`gs2m.TrainConfig` fields (``train.lr_means = 1e-4`` in a config file)."""


@dataclass
class Inputs:
    """What :func:`prepare_inputs` found.

    Attributes:
        dataset: the posed images (cameras, images, masks, sparse points), at working resolution.
        format: ``images`` (SfM was run), ``colmap``, ``nerf`` or ``dtu``.
        path: the input folder.
        names: every input image name.
        registered: the names of the images used (registered by SfM, or all of a dataset).
        rejected: the names of the images SfM could not register.
        downscale: the integer factor applied to the images.
        masks: where the masks came from (``None``: no masks).
        model_dir: the COLMAP workspace the cameras came from (SfM or the input), else None.
    """

    dataset: Dataset
    format: str
    path: Path
    names: list[str]
    registered: list[str]
    rejected: list[str]
    downscale: int = 1
    masks: Optional[str] = None
    model_dir: Optional[Path] = None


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


# --------------------------------------------------------------------------- run bookkeeping


class _Run:
    """Notices, stage timings, progress bars and the JSON event log of one run."""

    def __init__(self, options: ReconstructOptions) -> None:
        self.options = options
        self.quiet = options.quiet
        self.notices: list[str] = []
        self.stages: list[dict] = []
        self.start = time.perf_counter()
        self._json = None
        if options.log_json:
            self._json = sys.stdout if options.log_json == "-" else open(options.log_json, "w", buffering=1)

    def event(self, event_name: str, **data: Any) -> None:
        if self._json is not None:
            self._json.write(json.dumps({"event": event_name, "time": round(time.perf_counter() - self.start, 3), **data},
                                        default=str) + "\n")
            self._json.flush()

    def notice(self, message: str) -> None:
        self.notices.append(message)
        logger.info(message)
        self.event("notice", message=message)
        if not self.quiet:
            print(f"gs2m: {message}", file=sys.stderr, flush=True)

    def bar(self, total: Optional[int], desc: str, initial: int = 0, unit: str = "it") -> Any:
        from tqdm import tqdm  # type: ignore[import-untyped, unused-ignore]

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=self.quiet, dynamic_ncols=True,
                    file=sys.stderr, leave=True)

    @contextmanager
    def stage(self, name: str) -> Iterator[dict]:
        record: dict = {"name": name, "seconds": 0.0, "note": ""}
        self.event("stage_start", stage=name)
        start = time.perf_counter()
        try:
            yield record
        finally:
            record["seconds"] = round(time.perf_counter() - start, 2)
            self.stages.append(record)
            self.event("stage_end", stage=name, seconds=record["seconds"], note=record["note"])

    def close(self) -> None:
        if self._json is not None and self._json is not sys.stdout:
            self._json.close()
        self._json = None


def _fingerprint(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _read_state(workdir: Path) -> dict:
    try:
        return json.loads((workdir / "state.json").read_text())
    except (OSError, ValueError):
        return {}


def _write_state(workdir: Path, state: dict) -> None:
    tmp = workdir / ".state.json.tmp"
    tmp.write_text(json.dumps(state, indent=2, default=str))
    os.replace(tmp, workdir / "state.json")


# --------------------------------------------------------------------------- config files


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(value) if not (isinstance(value, float) and not math.isfinite(value)) else ("inf" if value > 0 else "-inf" if value < 0 else "nan")
    return json.dumps(str(value))


def write_config(path: Union[str, Path], options: ReconstructOptions, train: Optional[TrainConfig] = None) -> None:
    """Write the options (and the resolved training configuration) as a flat TOML file.

    Unset options (``None``) are written as comments; ``train.<field>`` keys hold the
    :class:`gs2m.TrainConfig` actually used.
    """
    lines = ["# gs2m reconstruct configuration (re-run with: gs2m reconstruct INPUT --config THIS_FILE)"]
    for f in dataclasses.fields(ReconstructOptions):
        if f.name in ("train", "quiet", "log_json", "resume", "workdir"):
            continue
        value = getattr(options, f.name)
        lines.append(f"# {f.name} = (automatic)" if value is None else f"{f.name} = {_toml_value(value)}")
    if train is not None:
        for key, value in dataclasses.asdict(train).items():
            lines.append(f"train.{key} = {_toml_value(value)}")
    else:
        for key, value in options.train.items():
            lines.append(f"train.{key} = {_toml_value(value)}")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def load_config(path: Union[str, Path]) -> dict:
    """Read a ``config.toml`` into a dict of :class:`ReconstructOptions` fields.

    Raises:
        InputError: the file is missing, not TOML, or has an unknown key (the valid ones are listed).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"--config {path} does not exist; check the path (a run's config is WORKDIR/config.toml)")
    try:
        import tomllib  # type: ignore[import-not-found]
    except ImportError:  # Python < 3.11
        try:
            import tomli as tomllib  # type: ignore[import-not-found, no-redef]
        except ImportError as err:
            raise InputError("--config needs Python 3.11+ (tomllib) or `pip install tomli`") from err
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"--config {path}: not a valid TOML file ({err}); fix the line it names") from err
    known = {f.name for f in dataclasses.fields(ReconstructOptions)} - {"quiet", "log_json", "resume"}
    train_fields = {f.name for f in dataclasses.fields(TrainConfig)}
    out: dict = {}
    for key, value in data.items():
        k = key.replace("-", "_")
        if k == "train":
            if not isinstance(value, dict):
                raise InputError(f"--config {path}: 'train' must be a table of TrainConfig fields")
            bad = sorted(set(value) - train_fields)
            if bad:
                raise InputError(f"--config {path}: unknown train.{bad[0]}; TrainConfig fields are {', '.join(sorted(train_fields))}")
            out["train"] = dict(value)
        elif k in known:
            out[k] = value
        else:
            raise InputError(f"--config {path}: unknown option {key!r}; valid options: {', '.join(sorted(known))}")
    return out


def _resolve_options(options: dict) -> ReconstructOptions:
    names = {f.name for f in dataclasses.fields(ReconstructOptions)}
    bad = sorted(set(options) - names)
    if bad:
        raise InputError(f"reconstruct: unknown option {bad[0]!r}; valid options: {', '.join(sorted(names))}")
    opts = ReconstructOptions(**options)
    if opts.preset not in PRESETS:
        raise InputError(f"--preset must be one of {', '.join(PRESETS)}, got {opts.preset!r}")
    if opts.input_format not in _FORMATS:
        raise InputError(f"--input-format must be one of {', '.join(_FORMATS)}, got {opts.input_format!r}")
    for name, low in (("iterations", 1), ("max_gaussians", 1), ("resolution", 0), ("checkpoint_every", 1), ("min_registered", 2)):
        value = getattr(opts, name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < low):
            raise InputError(f"--{name.replace('_', '-')} must be an integer >= {low}, got {value!r}")
    if opts.voxel_size is not None and not (opts.voxel_size > 0 and math.isfinite(opts.voxel_size)):
        raise InputError(f"--voxel-size must be a positive number, got {opts.voxel_size!r}")
    bad_train = sorted(set(opts.train) - {f.name for f in dataclasses.fields(TrainConfig)})
    if bad_train:
        raise InputError(f"train option {bad_train[0]!r} is not a TrainConfig field")
    return opts


# --------------------------------------------------------------------------- stage 1: inputs


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in _IMAGE_SUFFIXES)


def _detect(path: Path, forced: str) -> str:
    """The input kind: ``images`` or a dataset format; InputError for a missing/empty folder."""
    if not path.exists():
        raise InputError(f"input {path} does not exist; check the path (give the folder of photos)")
    if not path.is_dir():
        raise InputError(f"input {path} is not a folder; give the folder that holds the photos")
    if not any(path.iterdir()):
        raise InputError(f"input folder {path} is empty; copy the photos (PNG or JPEG) into it")
    if forced != "auto":
        return forced
    try:
        return detect_format(path)
    except InputError:
        if _image_files(path):
            return "images"
        raise InputError(
            f"input folder {path} has no photos (.png, .jpg, .jpeg) and no known dataset layout "
            "(COLMAP sparse/, transforms.json, cameras_sphere.npz); point it at the photos"
        ) from None


def _check_photos(folder: Path, masks: Optional[str]) -> tuple[list[str], tuple[int, int], bool]:
    """Decode every photo: corrupt files, too few photos and mixed sizes are refused up front.

    Returns:
        (names, (width, height), has_alpha)
    """
    from .images import read_image

    files = _image_files(folder)
    if len(files) < _MIN_IMAGES:
        raise InputError(
            f"input folder {folder} has {len(files)} photo{'s' if len(files) != 1 else ''}; structure from motion "
            f"needs at least {_MIN_IMAGES} overlapping photos of the object (20–200 work well), taken from around it"
        )
    bad: list[str] = []
    sizes: dict[tuple[int, int], list[str]] = {}
    alpha = False
    for f in files:
        try:
            img = read_image(f)
        except (InputError, OSError, ValueError) as err:
            bad.append(f"{f.name} ({err})")
            continue
        sizes.setdefault((img.shape[1], img.shape[0]), []).append(f.name)
        if img.ndim == 3 and img.shape[2] == 4 and int(img[..., 3].min()) < 255:
            alpha = True
    if bad:
        raise InputError(
            f"{len(bad)} of {len(files)} images in {folder} cannot be read: {'; '.join(bad)}. "
            "Re-export them as 8-bit PNG or JPEG, or move them out of the folder"
        )
    if len(sizes) > 1:
        parts = [f"{w}x{h}: {len(n)} ({', '.join(n[:3])}{', ...' if len(n) > 3 else ''})" for (w, h), n in
                 sorted(sizes.items(), key=lambda kv: -len(kv[1]))]
        raise InputError(
            f"the photos in {folder} have {len(sizes)} different sizes ({'; '.join(parts)}); gs2m trains on one "
            "size. Resize or crop them all to one size, or keep only the photos of one camera"
        )
    if masks is not None:
        mdir = _mask_dir(masks, folder)
        missing = [f.name for f in files if not (mdir / f"{f.stem}.png").is_file()]
        if missing:
            raise InputError(f"--masks {mdir}: no mask <stem>.png for {len(missing)} images ({', '.join(missing[:5])}); "
                             "add them (white = object) or drop --masks")
    (size,) = sizes
    return [f.name for f in files], size, alpha


def _mask_dir(masks: str, root: Path) -> Path:
    m = Path(masks)
    if not m.is_absolute() and (root / m).is_dir():
        m = root / m
    if not m.is_dir():
        raise InputError(f"--masks {masks}: not a folder; give the folder with one <image stem>.png per photo")
    return m


def _undistort_masks(sfm_dir: Path, image_dir: Path, names: list[str], masks: Optional[str]) -> Path:
    """Warp the masks (a masks folder or the photos' alpha) with the SfM undistortion.

    The undistorted workspace has RGB images only; running COLMAP's undistorter over the masks
    with the same model gives masks aligned with the undistorted images, named ``<stem>.png``.
    """
    import pycolmap

    from .images import read_image
    from .report import write_png

    src = sfm_dir / "mask_src"
    shutil.rmtree(src, ignore_errors=True)
    src.mkdir(parents=True)
    mdir = _mask_dir(masks, image_dir) if masks is not None else None
    for name in names:
        raw = read_image((mdir / f"{Path(name).stem}.png") if mdir is not None else image_dir / name)
        if mdir is not None:
            grey = raw[..., 0] if raw.ndim == 3 and raw.shape[2] < 3 else (raw[..., :3].astype(np.float32) @ [0.299, 0.587, 0.114]).astype(np.uint8) if raw.ndim == 3 else raw
        else:
            grey = raw[..., 3]
        write_png(src / name, np.repeat(grey[..., None], 3, axis=2))  # PNG bytes even under a .jpg name
    models = sorted((p for p in (sfm_dir / "sparse").iterdir() if (p / "images.bin").is_file()),
                    key=lambda p: pycolmap.Reconstruction(str(p)).num_reg_images(), reverse=True)
    out = sfm_dir / "mask_undistorted"
    shutil.rmtree(out, ignore_errors=True)
    from .sfm import _colmap_quiet

    with _colmap_quiet(pycolmap, True):
        pycolmap.undistort_images(str(out), str(models[0]), str(src))
    final = sfm_dir / "masks"
    shutil.rmtree(final, ignore_errors=True)
    final.mkdir()
    for f in (out / "images").iterdir():
        img = read_image(f)
        write_png(final / f"{f.stem}.png", img if img.ndim == 2 else img[..., 0])
    shutil.rmtree(src, ignore_errors=True)
    shutil.rmtree(out, ignore_errors=True)
    return final


def _downscale_dataset(data: Dataset, factor: int) -> Dataset:
    from .datasets import _downscale, camera_extent

    if factor == 1:
        return data
    cams = [c.scaled(1.0 / factor) for c in data.cameras]
    images = [_downscale(im, factor, p) for im, p in zip(data.images, data.image_paths)]
    masks = None if data.masks is None else [_downscale(m, factor, p) for m, p in zip(data.masks, data.image_paths)]
    return dataclasses.replace(data, cameras=cams, images=images, masks=masks, extent=camera_extent(cams))


def _factor(width: int, height: int, resolution: int) -> int:
    long_side = max(width, height)
    return 1 if resolution == 0 or long_side <= resolution else math.ceil(long_side / resolution)


def prepare_inputs(path: Union[str, Path], workdir: Union[str, Path], options: Optional[ReconstructOptions] = None,
                   *, kind: Optional[str] = None, notice: Callable[[str], None] = logger.info) -> Inputs:
    """Stage 1: posed images at working resolution, from photos (SfM) or a dataset folder.

    Args:
        path: a photo folder, a COLMAP workspace, a NeRF transforms folder or a DTU folder.
        workdir: the work directory (SfM writes ``workdir/sfm/``).
        options: the run's options (the preset gives the default resolution).
        kind: the detected kind (``images``, ``colmap``, ``nerf``, ``dtu``); detected when None.
        notice: called with each message worth telling the user (downscale, masks, rejections).

    Raises:
        InputError: a missing or empty folder, too few / unreadable / mixed-size photos, a bad
            dataset file (the message names the file and the fix).
        SfmError: structure from motion registered too few images (the message names them).
    """
    from . import sfm

    opts = options or ReconstructOptions()
    path, workdir = Path(path), Path(workdir)
    kind = kind or _detect(path, opts.input_format)
    resolution = PRESETS[opts.preset]["resolution"] if opts.resolution is None else opts.resolution
    if kind == "images":
        names, (width, height), alpha = _check_photos(path, opts.masks)
        result = sfm.run(path, workdir / "sfm", matcher=opts.matcher, min_registered=opts.min_registered, quiet=True)
        for line in result.log:
            logger.info("sfm: %s", line)
        share = len(result.registered) / len(names)
        if result.unregistered:
            notice(f"structure from motion registered {len(result.registered)} of {len(names)} images "
                   f"({100 * share:.0f} %); not registered: {', '.join(result.unregistered)}"
                   + ("  — below 80 %: add photos between those views" if share < 0.8 else ""))
        mask_dir, mask_note = None, None
        if opts.masks is not None or alpha:
            mask_dir = _undistort_masks(workdir / "sfm", path, result.registered, opts.masks)
            mask_note = f"from {'--masks ' + opts.masks if opts.masks else 'the images’ alpha channel'}"
            notice(f"masks {mask_note} (undistorted with the SfM cameras)")
        data = load_dataset(result.model_path, masks=mask_dir)
        model_dir: Optional[Path] = result.model_path
        registered, rejected = result.registered, result.unregistered
    else:
        masks = opts.masks
        try:
            data = load_dataset(path, masks=masks, format=kind)
            model_dir = path if kind == "colmap" else None
        except InputError as err:
            if kind != "colmap" or "PINHOLE" not in str(err):
                raise
            data, model_dir = _undistort_colmap(path, workdir, masks, notice)
        names = [p.name for p in data.image_paths]
        registered, rejected = list(names), []
        mask_note = None if data.masks is None else (f"from --masks {masks}" if masks else "from the dataset (alpha or mask files)")
        width, height = data.cameras[0].width, data.cameras[0].height
        if len({(c.width, c.height) for c in data.cameras}) > 1:
            raise InputError(f"{path}: the images have different sizes; gs2m trains on one size — resize them to one")
    factor = _factor(width, height, resolution)
    if factor > 1:
        data = _downscale_dataset(data, factor)
        notice(f"photos are {width}x{height}: training at {data.cameras[0].width}x{data.cameras[0].height} "
               f"(downscale x{factor}, long side <= {resolution}); set --resolution 0 to keep the full size")
    return Inputs(data, kind, path, names, sorted(registered), sorted(rejected), factor, mask_note, model_dir)


def _undistort_colmap(path: Path, workdir: Path, masks: Optional[str], notice: Callable[[str], None]) -> tuple[Dataset, Path]:
    """A COLMAP workspace with distorted cameras: undistort it to PINHOLE into the workdir."""
    import pycolmap

    from .datasets import _colmap_model_dir

    model = _colmap_model_dir(path)
    out = workdir / "undistorted_input"
    shutil.rmtree(out, ignore_errors=True)
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        pycolmap.undistort_images(str(out), str(model), str(path / "images"))
        data = load_dataset(out, masks=masks, format="colmap")
    except (RuntimeError, ValueError, InputError) as err:
        raise InputError(
            f"{model}: the cameras are not PINHOLE and COLMAP could not undistort them ({err}); undistort "
            "with `colmap image_undistorter` and give its output folder"
        ) from err
    notice(f"{model}: distorted camera model undistorted to PINHOLE into {out}")
    return data, out


# --------------------------------------------------------------------------- memory


def estimate_memory(dataset: Dataset, max_gaussians: int) -> dict:
    """Device memory a training run needs, before anything is allocated.

    Returns:
        dict with **total_bytes** (Gaussians at the cap + images + per-size scratch),
        **largest_buffer_bytes** (the biggest single buffer: the activated SH colours at the cap,
        or one view's image) and **images_bytes**.
    """
    pixels = [c.width * c.height for c in dataset.cameras]
    images = sum(pixels) * 4 * 4
    scratch = max(pixels) * _BYTES_PER_PIXEL_SCRATCH
    return {
        "total_bytes": max_gaussians * _BYTES_PER_GAUSSIAN + images + scratch,
        "largest_buffer_bytes": max(max_gaussians * _LARGEST_PER_GAUSSIAN, max(pixels) * _BYTES_PER_PIXEL_SCRATCH),
        "images_bytes": images,
        "gaussian_bytes": _BYTES_PER_GAUSSIAN,
    }


def _fit_memory(dataset: Dataset, opts: ReconstructOptions, adapter: dict, notice: Callable[[str], None]) -> int:
    """The Gaussian cap, checked against the adapter's buffer limits (GpuMemoryError if it cannot fit)."""
    limits = adapter.get("limits", {})
    per_buffer = min(int(limits.get("max_storage_buffer_binding_size", 1 << 62)), int(limits.get("max_buffer_size", 1 << 62)))
    mib = 1 << 20
    cap = PRESETS[opts.preset]["max_gaussians"] if opts.max_gaussians is None else opts.max_gaussians
    fit = per_buffer // _LARGEST_PER_GAUSSIAN
    view = max(c.width * c.height for c in dataset.cameras) * _BYTES_PER_PIXEL_SCRATCH
    if view > per_buffer:
        c = dataset.cameras[0]
        raise GpuMemoryError(
            f"one {c.width}x{c.height} view needs a {view / mib:.0f} MiB buffer, over {adapter.get('name')}'s "
            f"{per_buffer / mib:.0f} MiB per-buffer limit; lower the working resolution with --resolution "
            f"{int(max(c.width, c.height) * math.sqrt(per_buffer / view) * 0.9)}"
        )
    if cap > fit:
        if opts.max_gaussians is not None:
            raise GpuMemoryError(
                f"--max-gaussians {cap:,} needs a {cap * _LARGEST_PER_GAUSSIAN / mib:.0f} MiB buffer, over "
                f"{adapter.get('name')}'s {per_buffer / mib:.0f} MiB per-buffer limit; use --max-gaussians {fit:,} or less"
            )
        notice(f"Gaussian cap lowered from {cap:,} to {fit:,}: the {adapter.get('name')} adapter holds at most "
               f"{per_buffer / mib:.0f} MiB per buffer (set --max-gaussians to choose)")
        cap = fit
    est = estimate_memory(dataset, cap)
    if adapter.get("device_type") == "Cpu":
        try:
            host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            host = 0
        if host and est["total_bytes"] > 0.8 * host:
            raise GpuMemoryError(
                f"the scene would need about {est['total_bytes'] / mib:,.0f} MiB with {cap:,} Gaussians, over 80 % of "
                f"this machine's {host / mib:,.0f} MiB (the CPU adapter uses host memory); lower --max-gaussians "
                "or --resolution"
            )
    return cap


# --------------------------------------------------------------------------- stage 2: train


def _train_config(opts: ReconstructOptions, cap: int) -> TrainConfig:
    preset = PRESETS[opts.preset]
    iterations = opts.iterations or preset["iterations"]
    base = TrainConfig(init_points=preset["init_points"]).scaled(iterations)
    short = PRESETS["fast"]["train"] if iterations < _SHORT_RUN else {}
    cfg = dataclasses.replace(base, seed=opts.seed, max_gaussians=cap, **{**short, **preset["train"]})
    return dataclasses.replace(cfg, **opts.train) if opts.train else cfg


def train_stage(inputs: Inputs, workdir: Union[str, Path], config: TrainConfig, *, adapter: Optional[str] = None,
                resume: bool = False, checkpoint_every: Optional[int] = None, run: Optional[_Run] = None,
                state: Optional[dict] = None) -> tuple[Trainer, list[list[float]], str]:
    """Stage 2: train the Gaussians (or take a finished training from the work directory).

    Writes ``workdir/checkpoints/train.ckpt`` and ``history.json`` every ``checkpoint_every``
    iterations and at the end; on Ctrl-C it checkpoints and re-raises ``KeyboardInterrupt``.

    Returns:
        ``(trainer, history, note)``: the trained trainer, ``[[iteration, loss, #Gaussians], ...]``
        and a note on what happened (skipped, resumed).

    Raises:
        InputError: the loss became NaN/Inf (the message points at ``--resume``), or a resume
            with changed settings.
        GpuMemoryError: the scene outgrew the device (the message names --max-gaussians/--resolution).
    """
    run = run or _Run(ReconstructOptions(quiet=True))
    workdir = Path(workdir)
    ckdir = workdir / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    ckpt, hist_path = ckdir / "train.ckpt", ckdir / "history.json"
    state = state if state is not None else {}
    key = _fingerprint({"inputs": state.get("inputs", {}).get("key"), "train": dataclasses.asdict(config)})
    prev = state.get("train", {})
    history: list[list[float]] = []
    data = inputs.dataset
    note = ""
    trainer = None
    if ckpt.is_file() and prev.get("key") == key and prev.get("done"):
        trainer = Trainer.resume(ckpt, data, config, adapter)
        history = json.loads(hist_path.read_text()) if hist_path.is_file() else []
        return trainer, history, f"skipped: finished in a previous run ({trainer.iteration} iterations)"
    if resume:
        if not ckpt.is_file():
            run.notice(f"--resume: no checkpoint in {ckdir}; training from the start")
        elif prev.get("key") != key:
            changed = sorted(k for k, v in dataclasses.asdict(config).items() if prev.get("config", {}).get(k) != v)
            raise InputError(
                f"--resume: the checkpoint in {ckdir} was made with other settings (changed: {', '.join(changed) or 'the inputs'}); "
                "re-run with the settings of that run, or drop --resume to train afresh"
            )
        else:
            trainer = Trainer.resume(ckpt, data, config, adapter)
            history = [h for h in (json.loads(hist_path.read_text()) if hist_path.is_file() else []) if h[0] <= trainer.iteration]
            note = f"resumed at iteration {trainer.iteration}"
            run.notice(f"resuming the training from {ckpt} at iteration {trainer.iteration} of {config.iterations}")
    elif ckpt.is_file() and prev.get("key") == key and not prev.get("done"):
        run.notice(f"an interrupted training (iteration {prev.get('iteration', '?')}) is in {ckdir}; starting afresh "
                   "(pass --resume to continue it)")
    if trainer is None:
        trainer = Trainer(data, config, adapter)
    state["train"] = {"key": key, "done": False, "iteration": trainer.iteration, "config": dataclasses.asdict(config)}
    _write_state(workdir, state)
    every = checkpoint_every or max(50, config.iterations // 10)
    last_saved = trainer.iteration if note else 0

    def save() -> None:
        trainer.save_checkpoint(ckpt)
        tmp = ckdir / ".history.json.tmp"
        tmp.write_text(json.dumps(history))
        os.replace(tmp, hist_path)
        state["train"]["iteration"] = trainer.iteration
        _write_state(workdir, state)

    bar = run.bar(config.iterations, "train", initial=trainer.iteration)
    try:
        while trainer.iteration < config.iterations:
            try:
                s = trainer.step()
            except InputError as err:
                where = (f"the last checkpoint {ckpt} is at iteration {last_saved}; re-run the same command with "
                         "--resume to continue from it" if last_saved else
                         "no checkpoint was written yet; re-run (perhaps with another --seed)")
                raise InputError(f"training stopped at iteration {trainer.iteration + 1}: {err}. {where}; if it happens "
                                 "again, lower the learning rates (train.lr_* in --config)") from err
            except GpuMemoryError as err:
                raise GpuMemoryError(f"{err}. The scene outgrew the device at {trainer.num_gaussians:,} Gaussians: "
                                     "lower --max-gaussians or --resolution") from err
            history.append([s["iteration"], round(float(s["loss"]), 6), s["num_gaussians"]])
            bar.update(1)
            bar.set_postfix(loss=f"{s['loss']:.4f}", gaussians=s["num_gaussians"], refresh=False)
            if s["iteration"] % 10 == 0 or s["iteration"] == config.iterations:
                run.event("progress", stage="train", iteration=s["iteration"], total=config.iterations,
                          loss=s["loss"], num_gaussians=s["num_gaussians"])
            if trainer.iteration % every == 0 and trainer.iteration < config.iterations:
                save()
                last_saved = trainer.iteration
    except KeyboardInterrupt:
        bar.close()
        save()
        msg = (f"interrupted at iteration {trainer.iteration} of {config.iterations}; checkpoint saved to {ckpt}. "
               "Run the same command with --resume to continue")
        run.notice(msg)
        raise
    finally:
        bar.close()
    save()
    state["train"]["done"] = True
    _write_state(workdir, state)
    return trainer, history, note


# --------------------------------------------------------------------------- stage 3: extract


def extract_stage(trainer: Trainer, inputs: Inputs, workdir: Union[str, Path], *, voxel_size: Optional[float] = None,
                  adapter: Optional[str] = None, run: Optional[_Run] = None) -> tuple[Any, dict]:
    """Stage 3: render every training view, write its maps, fuse the depths into a mesh.

    Each view's depth is used where the render's alpha is above 0.5 (and, with masks, inside the
    mask). With masks the pixels outside them are observed as free space (``free_space=True``),
    which carves the silhouettes, and every component of at least 500 faces is kept; without
    masks only the largest connected component is kept (the rest are floaters).

    Writes ``workdir/maps/<view>/{render,depth,normal}.png``, ``workdir/mesh.ply`` and
    ``workdir/preview.png``.

    Returns:
        ``(mesh, info)``: the ``trimesh.Trimesh`` and a dict with ``psnr_train``, ``preview`` and
        the mesh statistics.
    """
    from .mesh import extract_mesh
    from .report import depth_to_uint8, image_grid, normal_to_uint8, to_uint8, write_png

    run = run or _Run(ReconstructOptions(quiet=True))
    workdir = Path(workdir)
    data = inputs.dataset
    n = len(data.cameras)
    depths, colors, valid = [], [], []
    preview_rows, picks = [], set(np.linspace(0, n - 1, min(4, n)).round().astype(int).tolist())
    mse = []
    maps = workdir / "maps"
    bar = run.bar(n, "extract: render", unit="view")
    for i, cam in enumerate(data.cameras):
        out = trainer.render(cam)
        ok = out["alpha"] > 0.5
        target = data.images[i]
        if data.masks is not None:
            ok &= data.masks[i] > 0.5
            target = target * data.masks[i][..., None]  # composited over the black training background
        color = np.clip(out["color"], 0.0, 1.0)
        mse.append(float(np.mean((color - target) ** 2)))
        depths.append(np.where(ok, out["depth"], 0.0).astype(np.float32))
        colors.append(to_uint8(color))
        valid.append(ok)
        vdir = maps / Path(cam.name).stem
        vdir.mkdir(parents=True, exist_ok=True)
        dimg, _, _ = depth_to_uint8(out["depth"], out["alpha"] > 0.5)
        nimg = normal_to_uint8(out["normal"], out["alpha"] > 0.5)
        write_png(vdir / "render.png", colors[-1])
        write_png(vdir / "depth.png", dimg)
        write_png(vdir / "normal.png", nimg)
        if i in picks:
            preview_rows.append([to_uint8(target), colors[-1], dimg, nimg])
        bar.update(1)
    bar.close()
    write_png(workdir / "preview.png", image_grid(preview_rows))
    has_masks = data.masks is not None
    if voxel_size is None:
        voxel_size, why = _auto_voxel(depths, data.cameras)
        run.notice(f"TSDF voxel size {voxel_size:.4g} ({why}); set --voxel-size to choose")
    fbar = run.bar(1, "extract: fuse", unit="mesh")
    mesh = extract_mesh(depths, data.cameras, colors=colors, masks=valid, voxel_size=voxel_size,
                        free_space=has_masks, keep=_MASKED_MIN_FACES if has_masks else "largest",
                        out=workdir / "mesh.ply", adapter=adapter)
    fbar.update(1)
    fbar.close()
    stats = dict(mesh.metadata["gs2m"]["stats"])
    psnr = float(-10 * np.log10(max(float(np.mean(mse)), 1e-12)))
    info = {"psnr_train": psnr, "preview": "preview.png", "stats": stats, "free_space": has_masks}
    return mesh, info


def _auto_voxel(depths: list[np.ndarray], cameras: list[Camera]) -> tuple[float, str]:
    """The larger of one pixel's footprint at the median depth and the volume's longest side / 512.

    Finer voxels than a pixel only add faces (and fusion time) without detail.
    """
    pts, footprints = [], []
    for d, cam in zip(depths, cameras):
        v, u = np.nonzero(d > 0)
        if len(v) == 0:
            continue
        step = max(1, len(v) // 2000)
        v, u, z = v[::step], u[::step], d[v[::step], u[::step]].astype(np.float64)
        x = np.stack([(u + 0.5 - cam.K[0, 2]) / cam.K[0, 0] * z, (v + 0.5 - cam.K[1, 2]) / cam.K[1, 1] * z, z], 1)
        pts.append((x - cam.viewmat[:3, 3]) @ cam.viewmat[:3, :3])
        footprints.append(float(np.median(z)) / float(cam.K[0, 0]))
    if not pts:
        raise InputError("extract: no view has depth where the render is opaque; the training did not converge — "
                         "train longer (--iterations) or check the inputs")
    allp = np.concatenate(pts)
    lo, hi = np.percentile(allp, 1, axis=0), np.percentile(allp, 99, axis=0)
    by_volume = float((hi - lo).max()) / 512
    by_pixel = float(np.median(footprints))
    if by_pixel >= by_volume:
        return by_pixel, "one pixel at the median depth"
    return by_volume, "the volume's longest side / 512"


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
        "stats": stats,
    }


# --------------------------------------------------------------------------- stage 4: export


def _rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """COLMAP (w, x, y, z) quaternion of a rotation matrix."""
    m = np.asarray(R, np.float64)
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def write_cameras(folder: Union[str, Path], dataset: Dataset) -> Path:
    """The cameras as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cams = ["# Camera list: CAMERA_ID, MODEL, WIDTH, HEIGHT, fx, fy, cx, cy (gs2m working resolution)"]
    ims = ["# Image list: IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME (world-to-camera)"]
    for i, c in enumerate(dataset.cameras, start=1):
        K = c.K
        cams.append(f"{i} PINHOLE {c.width} {c.height} {K[0, 0]!r} {K[1, 1]!r} {K[0, 2]!r} {K[1, 2]!r}")
        q, t = _rotmat_to_qvec(c.viewmat[:3, :3]), c.viewmat[:3, 3]
        ims.append(f"{i} {' '.join(repr(float(v)) for v in q)} {' '.join(repr(float(v)) for v in t)} {i} {c.name}")
        ims.append("")
    pts = ["# 3D point list: POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"]
    if dataset.points is not None and dataset.point_colors is not None:
        rgb = (np.clip(dataset.point_colors, 0, 1) * 255).round().astype(int)
        for j, (p, col) in enumerate(zip(dataset.points, rgb), start=1):
            pts.append(f"{j} {p[0]!r} {p[1]!r} {p[2]!r} {col[0]} {col[1]} {col[2]} 0")
    for name, lines in (("cameras.txt", cams), ("images.txt", ims), ("points3D.txt", pts)):
        (folder / name).write_text("\n".join(lines) + "\n")
    return folder


def export_stage(trainer: Trainer, inputs: Inputs, workdir: Union[str, Path], history: list[list[float]],
                 out: Optional[Union[str, Path]] = None) -> dict:
    """Stage 4: ``splats.ply``, ``cameras/``, ``loss.png`` and the mesh copied to ``out`` (atomically).

    Returns:
        dict of the output paths.
    """
    from .report import line_chart, write_png

    workdir = Path(workdir)
    outputs = {"work directory": str(workdir)}
    trainer.export_splats(workdir / "splats.ply")
    outputs["splats (INRIA 3DGS PLY: SuperSplat, Brush)"] = str(workdir / "splats.ply")
    write_cameras(workdir / "cameras", inputs.dataset)
    outputs["cameras (COLMAP text model)"] = str(workdir / "cameras")
    outputs["per-view maps"] = str(workdir / "maps")
    if len(history) >= 2:
        h = np.asarray(history, np.float64)
        write_png(workdir / "loss.png", line_chart(h[:, 0].tolist(), [h[:, 1].tolist(), h[:, 2].tolist()]))
        outputs["loss curve"] = str(workdir / "loss.png")
    mesh_path = workdir / "mesh.ply"
    if out is not None:
        target = Path(out)
        tmp = target.with_name(f".{target.name}.tmp")
        shutil.copyfile(mesh_path, tmp)
        os.replace(tmp, target)
        mesh_path = target
    outputs["mesh (PLY, vertex colours)"] = str(mesh_path)
    outputs["report"] = str(workdir / "report.md")
    return outputs


# --------------------------------------------------------------------------- the whole run


def _paths(input_path: Path, out: Optional[Union[str, Path]], workdir: Optional[str]) -> tuple[Optional[Path], Path]:
    """(mesh path or None, workdir), checked for writability before anything is created."""
    mesh_path = None
    if out is not None:
        o = Path(out)
        if o.is_dir() or str(out).endswith(os.sep):
            mesh_path, default_wd = o / "mesh.ply", o
        else:
            if o.suffix.lower() not in (".ply", ""):
                raise InputError(f"--out {o}: the mesh is written as PLY; give a path ending in .ply (or a folder)")
            mesh_path = o if o.suffix else o.with_suffix(".ply")
            default_wd = mesh_path.with_name(mesh_path.stem + "_gs2m")
    else:
        default_wd = Path.cwd() / f"{input_path.resolve().name}_gs2m"
    wd = Path(workdir) if workdir else default_wd
    for what, p in (("--out", mesh_path.parent if mesh_path is not None else None), ("--workdir", wd)):
        if p is None:
            continue
        probe = p
        while not probe.exists():
            probe = probe.parent
        if not probe.is_dir():
            raise InputError(f"{what} {p}: {probe} is a file, not a folder; choose another path")
        if not os.access(probe, os.W_OK | os.X_OK):
            raise InputError(f"{what} {p}: {probe} is not writable; choose a folder you can write to (or fix its permissions)")
    if mesh_path is not None and mesh_path.exists() and not os.access(mesh_path, os.W_OK):
        raise InputError(f"--out {mesh_path}: the file exists and is not writable; choose another path")
    return mesh_path, wd


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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
    from .devices import adapter_info
    from .report import write_report

    opts = _resolve_options(options)
    run = _Run(opts)
    try:
        return _reconstruct(Path(input), out, opts, run, adapter_info, write_report)
    finally:
        run.close()


def _reconstruct(input_path: Path, out: Optional[Union[str, Path]], opts: ReconstructOptions, run: _Run,
                 adapter_info: Callable[..., dict], write_report: Callable[..., Any]) -> Result:
    kind = _detect(input_path, opts.input_format)
    mesh_path, workdir = _paths(input_path, out, opts.workdir)
    adapter = adapter_info(opts.adapter)  # AdapterError before anything is written
    if kind == "images":
        _check_photos(input_path, opts.masks)  # bad photos are refused before the work directory exists
    created = not workdir.exists()
    workdir.mkdir(parents=True, exist_ok=True)
    state = _read_state(workdir)
    report: dict = {
        "status": "running",
        "gs2m_version": _version(),
        "command": " ".join(sys.argv) if sys.argv and sys.argv[0].endswith("gs2m") else None,
        "adapter": {k: adapter.get(k) for k in ("name", "backend", "device_type", "driver")},
        "load_average": " / ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "config": {k: v for k, v in dataclasses.asdict(opts).items() if k not in ("quiet", "log_json")},
    }
    run.event("start", input=str(input_path), input_kind=kind, workdir=str(workdir), adapter=report["adapter"])
    if opts.materials or opts.lambda_ref is not None:
        run.notice("not yet implemented: materials are ignored (--materials / --lambda-ref are recorded in "
                   "config.toml; the material stage does not exist yet, so the mesh has vertex colours only)")
    write_config(workdir / "config.toml", opts)
    trained = False
    try:
        inputs_key = _fingerprint({"input": str(input_path.resolve()), "kind": kind, "masks": opts.masks,
                                   "resolution": opts.resolution if opts.resolution is not None else PRESETS[opts.preset]["resolution"],
                                   "matcher": opts.matcher, "min_registered": opts.min_registered})
        with run.stage("sfm" if kind == "images" else "load") as rec:
            sfm_done = state.get("inputs", {}).get("key") == inputs_key and (workdir / "sfm" / "undistorted").is_dir()
            if kind == "images" and sfm_done:
                inputs = _reload_sfm(input_path, workdir, opts, state["inputs"], run.notice)
                rec["note"] = "skipped: SfM finished in a previous run"
            else:
                inputs = prepare_inputs(input_path, workdir, opts, kind=kind, notice=run.notice)
            state["inputs"] = {"key": inputs_key, "registered": inputs.registered, "rejected": inputs.rejected,
                               "names": inputs.names, "downscale": inputs.downscale, "masks": inputs.masks}
            _write_state(workdir, state)
            if not rec["note"]:
                rec["note"] = (f"{len(inputs.registered)}/{len(inputs.names)} images registered" if kind == "images"
                               else f"{len(inputs.registered)} views ({kind})")
        data = inputs.dataset
        cap = _fit_memory(data, opts, adapter, run.notice)
        config = _train_config(opts, cap)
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
                                                 checkpoint_every=opts.checkpoint_every, run=run, state=state)
            done_here = len([h for h in history if not note.startswith("skipped")])
            rec["note"] = note or f"{config.iterations} iterations, {trainer.num_gaussians:,} Gaussians"
            train_seconds = time.perf_counter() - t0
        extract_key = _fingerprint({"train": state["train"]["key"], "voxel_size": opts.voxel_size,
                                     "keep": _MASKED_MIN_FACES})
        with run.stage("extract") as rec:
            prev = state.get("extract", {})
            if prev.get("key") == extract_key and (workdir / "mesh.ply").is_file() and note.startswith("skipped"):
                import trimesh

                mesh = trimesh.load(workdir / "mesh.ply", process=False)
                info = prev["info"]
                mesh.metadata["gs2m"] = {"stats": info.get("stats", {})}
                rec["note"] = "skipped: mesh extracted in a previous run"
            else:
                mesh, info = extract_stage(trainer, inputs, workdir, voxel_size=opts.voxel_size, adapter=opts.adapter, run=run)
                state["extract"] = {"key": extract_key, "info": info}
                _write_state(workdir, state)
                rec["note"] = f"{len(mesh.faces):,} faces, {'watertight' if mesh.is_watertight else 'not watertight'}"
        with run.stage("export") as rec:
            outputs = export_stage(trainer, inputs, workdir, history, mesh_path)
            rec["note"] = "splats, cameras, maps, report"
        h = np.asarray(history, np.float64) if history else np.zeros((0, 3))
        report["training"] = {
            "iterations": trainer.iteration, "seed": config.seed, "num_gaussians": trainer.num_gaussians,
            "max_gaussians": cap, "seconds": round(train_seconds, 2),
            "iterations_per_second": done_here / train_seconds if done_here and train_seconds > 0 else 0.0,
            "loss_first": float(h[0, 1]) if len(h) else None, "loss_last": float(h[-1, 1]) if len(h) else None,
            "loss_min": float(h[:, 1].min()) if len(h) else None, "loss_max": float(h[:, 1].max()) if len(h) else None,
            "gaussians_first": int(h[0, 2]) if len(h) else None, "gaussians_min": int(h[:, 2].min()) if len(h) else None,
            "gaussians_max": int(h[:, 2].max()) if len(h) else None, "curve_from": int(h[0, 0]) if len(h) else None,
            "loss_plot": "loss.png" if len(h) >= 2 else None, "psnr_train": info.get("psnr_train"),
            "materials": "requested, not yet implemented: ignored" if (opts.materials or opts.lambda_ref is not None) else "off",
            "config": dataclasses.asdict(config),
        }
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


def _reload_sfm(path: Path, workdir: Path, opts: ReconstructOptions, prev: dict, notice: Callable[[str], None]) -> Inputs:
    """The inputs of a finished SfM stage, read back from the work directory."""
    masks = workdir / "sfm" / "masks"
    data = load_dataset(workdir / "sfm" / "undistorted", masks=masks if prev.get("masks") else None)
    factor = int(prev.get("downscale", 1))
    data = _downscale_dataset(data, factor)
    notice(f"structure from motion finished in a previous run ({len(prev['registered'])} of {len(prev['names'])} "
           f"images registered): reusing {workdir / 'sfm'}")
    return Inputs(data, "images", path, prev["names"], prev["registered"], prev["rejected"], factor, prev.get("masks"),
                  workdir / "sfm" / "undistorted")


def _finish_report(report: dict, run: _Run, est: Optional[dict]) -> None:
    report["stages"] = run.stages
    report["total_seconds"] = round(time.perf_counter() - run.start, 2)
    report["notices"] = run.notices
    mem: dict[str, Any] = {"peak_rss_mib": round(_peak_rss_mib(), 1)}
    if est is not None:
        mem["estimated_gpu_mib"] = round(est["total_bytes"] / (1 << 20), 1)
        mem["estimate"] = "max_gaussians x %d B + images + per-view scratch" % est["gaussian_bytes"]
    report["memory"] = mem


def _summary(report: dict, run: _Run) -> None:
    run.event("summary", report={k: report.get(k) for k in ("status", "stages", "total_seconds", "mesh", "memory")})
    if run.quiet:
        return
    t, m, i = report["training"], report["mesh"], report["inputs"]
    stages = ", ".join(f"{s['name']} {s['seconds']:.1f} s" for s in report["stages"])
    print(f"gs2m: done in {report['total_seconds']:.1f} s ({stages})\n"
          f"  images: {len(i['registered'])}/{i['num_images']} used at {i['width']}x{i['height']}"
          f"{'; rejected: ' + ', '.join(i['rejected']) if i['rejected'] else ''}\n"
          f"  training: {t['iterations']} iterations, {t['num_gaussians']:,} Gaussians, train-view PSNR "
          f"{t['psnr_train']:.2f} dB\n"
          f"  mesh: {m['vertices']:,} vertices, {m['faces']:,} faces, "
          f"{'watertight' if m['watertight'] else 'not watertight'} -> {m['path']}\n"
          f"  report: {report['outputs']['report']}", flush=True)


def _version() -> str:
    try:
        from ._core import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "?"
