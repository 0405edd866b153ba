"""Structure from motion on a folder of photos with pycolmap (CPU).

Pipeline of :func:`run`: affine-adapted SIFT feature extraction (one shared
SIMPLE_RADIAL camera when all images have the same size), exhaustive matching
(≤ 50 images) or sequential matching, incremental mapping; the model with
the most registered images is kept and undistorted to PINHOLE cameras into
``workdir/undistorted`` (``images/`` + ``sparse/``), a COLMAP workspace that
:func:`gs2m.datasets.load_dataset` reads.

:func:`align_similarity` (Umeyama) maps the arbitrary SfM frame onto known
camera centres.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, SfmError

__all__ = ["SfmResult", "align_similarity", "run"]

logger = logging.getLogger("gs2m")

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")
_EXHAUSTIVE_MAX = 50
_MATCHERS = ("auto", "exhaustive", "sequential")


@dataclass
class SfmResult:
    """Outcome of :func:`run`.

    Attributes:
        model_path: the undistorted COLMAP workspace (``images/`` and
            ``sparse/`` with PINHOLE cameras); pass it to ``load_dataset``.
        registered: names of the images with a pose, sorted.
        unregistered: names of the images SfM could not place, sorted.
        num_points: number of 3D points of the kept model.
        log: one line per pipeline step (what ran, counts, seconds).
    """

    model_path: Path
    registered: list[str]
    unregistered: list[str]
    num_points: int
    log: list[str] = field(default_factory=list)


def run(
    image_dir: str | Path,
    workdir: str | Path,
    *,
    matcher: str = "auto",
    min_registered: int = 3,
    quiet: bool = False,
    seed: int = 0,
    num_threads: int = 1,
) -> SfmResult:
    """Recover camera poses and sparse points from a folder of photos.

    ``workdir`` receives ``database.db``, ``sparse/<i>/`` (the distorted
    models) and ``undistorted/``; these three are replaced on a re-run.

    Args:
        image_dir: folder of PNG/JPEG photos (RGBA is fine: COLMAP reads them
            as grey for features).
        workdir: output folder (created if needed).
        matcher: ``"auto"`` (exhaustive up to 50 images, sequential above),
            ``"exhaustive"`` or ``"sequential"`` (for ordered video frames).
        min_registered: fewest registered images accepted (≥ 2).
        quiet: silence COLMAP's own log below errors.
        seed: seed of COLMAP's random sampling (RANSAC, mapper).
        num_threads: threads of every step. 1 (the default) makes the result repeatable: the
            same photos and seed give the same poses, bit for bit. More threads (-1: all
            cores) are faster on large photo sets, but COLMAP's multi-threaded feature
            extraction and matching vary slightly from run to run (on the 24-image sample:
            camera parameters up to 0.07 px apart, point counts 2361 against 2371).

    Returns:
        The result; ``model_path`` is ``workdir/undistorted``.

    Raises:
        InputError: missing/empty image folder, bad ``matcher`` or
            ``min_registered``.
        SfmError: COLMAP failed or registered fewer than ``min_registered``
            images (the message names the images that failed).
    """
    import pycolmap

    image_dir = Path(image_dir)
    names = _list_images(image_dir)
    if matcher not in _MATCHERS:
        raise InputError(f"matcher must be one of {_MATCHERS}, got {matcher!r}")
    if min_registered < 2:
        raise InputError(f"min_registered must be >= 2, got {min_registered}")
    if len(names) < min_registered:
        raise SfmError(
            f"{image_dir}: only {len(names)} images, fewer than min_registered={min_registered}; "
            "add more overlapping photos"
        )
    workdir = Path(workdir)
    paths = _fresh_workdir(workdir)
    log: list[str] = []
    pycolmap.set_random_seed(seed)
    with _colmap_quiet(pycolmap, quiet):
        _extract(pycolmap, paths["database"], image_dir, names, num_threads, log)
        _match(pycolmap, paths["database"], len(names), matcher, num_threads, log)
        index, rec = _map(pycolmap, paths, image_dir, seed, num_threads, log)
        registered = sorted(im.name for im in rec.images.values() if im.has_pose)
        unregistered = sorted(set(names) - set(registered))
        _check_registered(image_dir, names, registered, unregistered, min_registered)
        _check_intrinsics(image_dir, rec)
        _undistort(pycolmap, paths, index, image_dir, num_threads, log)
    return SfmResult(paths["undistorted"], registered, unregistered, rec.num_points3D(), log)


def align_similarity(
    src_points: np.ndarray, dst_points: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ≈ scale · R @ src + t`` (Umeyama 1991).

    Args:
        src_points: (N, 3) points, e.g. SfM camera centres (any float dtype).
        dst_points: (N, 3) corresponding points, e.g. true camera centres.

    Returns:
        ``(scale, R, t)``: float scale > 0, (3, 3) float64 rotation with
        det +1, (3,) float64 translation.

    Raises:
        InputError: shapes differ or are not (N, 3) with N ≥ 3, non-finite
            values, or the source points are all (nearly) coincident.
    """
    src = np.asarray(src_points, dtype=np.float64)
    dst = np.asarray(dst_points, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 3:
        raise InputError(
            f"align_similarity needs two (N, 3) arrays with N >= 3, got {src.shape} and {dst.shape}"
        )
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise InputError("align_similarity: points contain NaN/inf")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_src, dst - mu_dst
    var_src = float((a**2).sum()) / len(src)
    if var_src < 1e-20:
        raise InputError("align_similarity: the source points coincide; no scale can be found")
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    scale = float(np.trace(np.diag(S) @ D)) / var_src
    t = mu_dst - scale * R @ mu_src
    return scale, R, t


def _list_images(image_dir: Path) -> list[str]:
    """Sorted image file names of the input folder; InputError when none."""
    if not image_dir.is_dir():
        raise InputError(f"image folder {image_dir} does not exist or is not a folder")
    names = sorted(
        p.name for p in image_dir.iterdir() if p.is_file() and p.suffix in _IMAGE_SUFFIXES
    )
    if not names:
        raise InputError(
            f"image folder {image_dir} has no images ({', '.join(_IMAGE_SUFFIXES)}); "
            "point it at the photos"
        )
    return names


def _fresh_workdir(workdir: Path) -> dict[str, Path]:
    """Create ``workdir`` and remove the outputs of a previous run."""
    workdir.mkdir(parents=True, exist_ok=True)
    paths = {
        "database": workdir / "database.db",
        "sparse": workdir / "sparse",
        "undistorted": workdir / "undistorted",
    }
    paths["database"].unlink(missing_ok=True)
    for key in ("sparse", "undistorted"):
        shutil.rmtree(paths[key], ignore_errors=True)
    paths["sparse"].mkdir()
    return paths


@contextlib.contextmanager
def _colmap_quiet(pycolmap: Any, quiet: bool) -> Iterator[None]:
    """Raise COLMAP's glog threshold to ERROR for the duration, if ``quiet``."""
    previous = pycolmap.logging.minloglevel
    if quiet:
        pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


@contextlib.contextmanager
def _step(log: list[str], what: str) -> Iterator[None]:
    """Time a pipeline step, log it, and turn COLMAP exceptions into SfmError."""
    start = time.perf_counter()
    try:
        yield
    except (RuntimeError, ValueError) as err:
        if isinstance(err, InputError):
            raise
        raise SfmError(f"COLMAP {what} failed: {err}") from err
    line = f"{what}: {time.perf_counter() - start:.1f} s"
    log.append(line)
    logger.info("sfm %s", line)


def _single_camera(pycolmap: Any, image_dir: Path, names: list[str]) -> bool:
    """True when all images share one size (then one camera is estimated)."""
    sizes = set()
    for name in names:
        cam = pycolmap.infer_camera_from_image(str(image_dir / name))
        sizes.add((cam.width, cam.height))
    return len(sizes) == 1


def _extract(
    pycolmap: Any, database: Path, image_dir: Path, names: list[str], threads: int, log: list[str]
) -> None:
    """SIFT features of every image on the CPU, with affine shape estimation.

    Affine-adapted SIFT matters on small views: on ground_checker_256 (24
    views, 256²) plain SIFT registered all views but placed the grazing view
    r_000 off by ~40 % of the scene extent (max camera-centre error 35-60 %
    over seeds); with ``estimate_affine_shape`` the max error was 0.4-0.5 %.
    """
    with _step(log, f"feature extraction ({len(names)} images)"):
        single = _single_camera(pycolmap, image_dir, names)
        mode = pycolmap.CameraMode.SINGLE if single else pycolmap.CameraMode.PER_IMAGE
        options = pycolmap.FeatureExtractionOptions()
        options.sift.estimate_affine_shape = True
        options.num_threads = threads
        pycolmap.extract_features(
            str(database),
            str(image_dir),
            image_names=names,
            camera_mode=mode,
            extraction_options=options,
            device=pycolmap.Device.cpu,
        )
    log.append(f"camera mode: {'one shared camera' if single else 'one camera per image'}")


def _match(pycolmap: Any, database: Path, count: int, matcher: str, threads: int, log: list[str]) -> None:
    """Exhaustive or sequential matching with geometric verification."""
    if matcher == "auto":
        matcher = "exhaustive" if count <= _EXHAUSTIVE_MAX else "sequential"
    options = pycolmap.FeatureMatchingOptions()
    options.num_threads = threads
    match = pycolmap.match_exhaustive if matcher == "exhaustive" else pycolmap.match_sequential
    with _step(log, f"{matcher} matching"):
        match(str(database), matching_options=options, device=pycolmap.Device.cpu)


def _map(
    pycolmap: Any, paths: dict[str, Path], image_dir: Path, seed: int, threads: int, log: list[str]
) -> tuple[int, Any]:
    """Incremental mapping; returns (index, reconstruction) of the largest model."""
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed, options.num_threads = seed, threads
    with _step(log, "incremental mapping"):
        models = pycolmap.incremental_mapping(
            str(paths["database"]), str(image_dir), str(paths["sparse"]), options=options
        )
    if not models:
        raise SfmError(
            f"{image_dir}: structure from motion registered no images (no initial pair "
            "with enough matches); the photos need more overlap and texture"
        )
    index = max(models, key=lambda k: models[k].num_reg_images())
    rec = models[index]
    log.append(
        f"{len(models)} model(s); kept model {index}: {rec.num_reg_images()} images, "
        f"{rec.num_points3D()} points"
    )
    return index, rec


def _check_registered(
    image_dir: Path, names: list[str], registered: list[str], unregistered: list[str], minimum: int
) -> None:
    """SfmError when fewer than ``minimum`` images were registered."""
    if len(registered) >= minimum:
        if unregistered:
            logger.warning(
                "sfm: %d images not registered: %s", len(unregistered), ", ".join(unregistered)
            )
        return
    raise SfmError(
        f"{image_dir}: structure from motion registered {len(registered)} of {len(names)} images "
        f"(need {minimum}); not registered: {', '.join(unregistered)}. Take more photos with "
        "more overlap between neighbours (≥ 60 %) of a textured, static, well-lit object"
    )


def _check_intrinsics(image_dir: Path, rec: Any) -> None:
    """SfmError when the mapper calibrated a camera to implausible intrinsics."""
    from .datasets import check_colmap_intrinsics

    for cam in rec.cameras.values():
        try:
            check_colmap_intrinsics(cam, f"structure from motion on {image_dir}", "the photos did not constrain "
                                    "the calibration: add photos from more viewpoints, or give known cameras "
                                    "(a COLMAP workspace or transforms.json)")
        except InputError as err:
            raise SfmError(str(err)) from None


def _undistort(
    pycolmap: Any, paths: dict[str, Path], index: int, image_dir: Path, threads: int, log: list[str]
) -> None:
    """Undistort the kept model to PINHOLE into ``undistorted/``."""
    with _step(log, "undistortion"):
        pycolmap.undistort_images(
            str(paths["undistorted"]), str(paths["sparse"] / str(index)), str(image_dir),
            num_threads=threads,
        )
