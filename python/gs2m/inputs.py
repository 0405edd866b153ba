"""Stage 1, the inputs: detection, photo checks, masks, downscaling, :func:`prepare_inputs`.

A photo folder goes through structure from motion (:mod:`gs2m.sfm`) and its masks (a folder or
the photos' alpha) through the same undistortion; a dataset folder is loaded as it is (a COLMAP
workspace with distorted cameras is undistorted first). Both end at the working resolution.
"""

from __future__ import annotations

import functools
import logging
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from .datasets import Dataset, detect_format, downscale_dataset, load_dataset
from .errors import InputError
from .options import MIN_IMAGES, ReconstructOptions, preset_value
from .progress import library_log

logger = logging.getLogger("gs2m")

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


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


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in _IMAGE_SUFFIXES)


def detect_input(path: Path, forced: str) -> str:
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


def check_photos(folder: Path, masks: Optional[str]) -> tuple[list[str], tuple[int, int], bool]:
    """Decode every photo: corrupt files, too few photos and mixed sizes are refused up front.

    Returns:
        (names, (width, height), has_alpha)
    """
    from .images import read_image

    files = _image_files(folder)
    if len(files) < MIN_IMAGES:
        raise InputError(
            f"input folder {folder} has {len(files)} photo{'s' if len(files) != 1 else ''}; structure from motion "
            f"needs at least {MIN_IMAGES} overlapping photos of the object (20–200 work well), taken from around it"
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
    """The ``--masks`` folder, relative paths tried against the photo folder first."""
    from .datasets import _resolve_mask_dir

    try:
        return _resolve_mask_dir(masks, root)
    except InputError as err:
        raise InputError(f"--masks: {err} (the folder holds one <image stem>.png per photo, white = object)") from None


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

    What COLMAP prints goes to ``workdir/sfm/colmap.log`` (on the console with ``options.verbose``).

    Raises:
        InputError: a missing or empty folder, too few / unreadable / mixed-size photos, a bad
            dataset file (the message names the file and the fix).
        SfmError: structure from motion registered too few images (the message names them).
    """
    from . import sfm

    opts = options or ReconstructOptions()
    path, workdir = Path(path), Path(workdir)
    kind = kind or detect_input(path, opts.input_format)
    resolution = preset_value(opts, "resolution")
    colmap_log = functools.partial(library_log, workdir / "sfm" / "colmap.log", verbose=opts.verbose, quiet=opts.quiet)
    if kind == "images":
        names, (width, height), alpha = check_photos(path, opts.masks)
        with colmap_log():
            result = sfm.run(path, workdir / "sfm", matcher=opts.matcher, min_registered=opts.min_registered,
                             seed=opts.seed, num_threads=opts.sfm_threads or -1)
        for line in result.log:
            logger.info("sfm: %s", line)
        share = len(result.registered) / len(names)
        if result.unregistered:
            notice(f"structure from motion registered {len(result.registered)} of {len(names)} images "
                   f"({100 * share:.0f} %); not registered: {', '.join(result.unregistered)}"
                   + ("  — below 80 %: add photos between those views" if share < 0.8 else ""))
        mask_dir, mask_note = None, None
        if opts.masks is not None or alpha:
            with colmap_log():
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
            with colmap_log():
                data, model_dir = _undistort_colmap(path, workdir, masks, notice)
        names = [p.name for p in data.image_paths]
        registered, rejected = list(names), []
        mask_note = None if data.masks is None else (f"from --masks {masks}" if masks else "from the dataset (alpha or mask files)")
        width, height = data.cameras[0].width, data.cameras[0].height
        if len({(c.width, c.height) for c in data.cameras}) > 1:
            raise InputError(f"{path}: the images have different sizes; gs2m trains on one size — resize them to one")
    factor = _factor(width, height, resolution)
    if factor > 1:
        data = downscale_dataset(data, factor)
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


def reload_sfm(path: Path, workdir: Path, prev: dict, notice: Callable[[str], None]) -> Inputs:
    """The inputs of a finished SfM stage, read back from the work directory (``prev``: its state)."""
    masks = workdir / "sfm" / "masks"
    data = load_dataset(workdir / "sfm" / "undistorted", masks=masks if prev.get("masks") else None)
    factor = int(prev.get("downscale", 1))
    data = downscale_dataset(data, factor)
    notice(f"structure from motion finished in a previous run ({len(prev['registered'])} of {len(prev['names'])} "
           f"images registered): reusing {workdir / 'sfm'}")
    return Inputs(data, "images", path, prev["names"], prev["registered"], prev["rejected"], factor, prev.get("masks"),
                  workdir / "sfm" / "undistorted")


def load_test_split(inputs: Inputs) -> Optional[Dataset]:
    """The held-out views of a NeRF-synthetic input (``transforms_test.json``), else None.

    Loaded at the training views' downscale, with the test images' own masks (alpha or mask
    files): a ``--masks`` folder names masks by image stem, which the train and test splits share.
    """
    if inputs.format != "nerf" or not (inputs.path / "transforms_test.json").is_file():
        return None
    return load_dataset(inputs.path, split="test", downscale=inputs.downscale, format="nerf", ncc_scale=1)
