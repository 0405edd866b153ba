"""The options of :func:`gs2m.reconstruct`: presets, their checks, and ``config.toml``.

An option left at ``None`` takes its preset's value (:func:`preset_value`); :func:`train_config`
turns the options into the :class:`gs2m.TrainConfig` of the run.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

from .errors import InputError
from .mesh import first_surface
from .training import TrainConfig
from .workdir import write_atomic

_FORMATS = ("auto", "images", "colmap", "nerf", "dtu")
#: Fewest photos structure from motion is tried on (and the default of ``min_registered``).
MIN_IMAGES = 3

#: The schedule of every run shorter than ``_SHORT_RUN`` iterations (any preset), set after the
#: schedule is scaled: short runs densify and trim less often and never reset opacities (a reset
#: every few iterations undoes them).
_SHORT_SCHEDULE: dict[str, Any] = {"densify_every": 25, "trim_every": 100, "opacity_reset_every": 0, "sh_up_every": 50}
_SHORT_RUN = 3000

#: Named presets: iterations, working resolution (long side), Gaussian cap, initial points,
#: materials (``fast`` leaves the material stage out: a quick look at the geometry);
#: ``train`` holds TrainConfig fields set after the schedule is scaled to ``iterations``.
#: ``fast`` is sized for about 6 minutes on 2 CPU cores (benchmarks/presets.py on the sample: 128 px
#: gave a better mesh per second than 256 px (24.7 against 21.4 dB after 500 and 400 iterations);
#: a 40k-Gaussian cap takes 0.42 s per iteration against 0.74 s at 93k, for an objects' Chamfer of
#: 2.33 % after 600 iterations against 2.15 % after 500). It raises the opacities every 27
#: iterations while densifying (3DGS-DR's normal propagation, scaled from every 1000 of 30000): on
#: the sample's mirror sphere the opaque first surface it builds hides what was fitted behind it,
#: objects' Chamfer 2.08 → 1.86 % (sphere 3.37 → 2.67 %, cube 0.98 → 0.95 %, Suzanne 1.30 → 1.40 %)
#: for 25.9 → 24.5 dB train-view PSNR.
PRESETS: dict[str, dict[str, Any]] = {
    "fast": {"iterations": 800, "resolution": 128, "max_gaussians": 40_000, "init_points": 20_000, "materials": False,
             "train": {**_SHORT_SCHEDULE, "opacity_raise_every": 27}},
    "default": {"iterations": 7_000, "resolution": 1600, "max_gaussians": 1_000_000, "init_points": 100_000,
                "materials": True, "train": {}},
    "quality": {"iterations": 30_000, "resolution": 1600, "max_gaussians": 2_000_000, "init_points": 100_000,
                "materials": True, "train": {}},
}
#: Options that belong to one invocation, not to the reconstruction: not read from a config file.
_PER_RUN = ("quiet", "verbose", "log_json", "resume", "viewer")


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
    """TSDF voxel edge in scene units; default one pixel's footprint at the median depth, at least
    the mesh volume's longest side / 512."""
    surface_opacity: Optional[float] = None
    """The mesh's depth maps take each pixel's first surface: the depth of the Gaussian at which
    the accumulated opacity reaches this, in [0, 0.5] (0.5: 2DGS's median depth); 0 fuses GS-2M's
    unbiased depth of the whole blend, which puts mirrors and metals behind their surface. Default
    :data:`gs2m.mesh.SURFACE_OPACITY` (0.3)."""
    glb: bool = True
    """Also write the mesh as a textured glTF 2.0 asset (``mesh.glb``: UV atlas, base colour and
    metallic-roughness textures baked from the views), next to the PLY."""
    materials: Optional[bool] = None
    """GS-2M's material stage: per-Gaussian albedo and roughness under a learned environment
    light, shaded by deferred PBR (off: the paper's "w/o BRDF" variant). Default from the preset
    (on, except ``fast``)."""
    lambda_ref: Optional[float] = None
    """λ_ref of the multi-view roughness supervision: an NCC error above it marks a surface as
    view-dependent (glossy). 0.9–1.1 for mirror-like objects, 0.6–0.9 semi-glossy, ≥ 1 treats
    everything as diffuse. Default 0.9."""
    seed: int = 0
    """Seed of the whole pipeline: structure from motion (with ``sfm_threads=1``) and training
    (initialisation, view order, densification). The same seed, inputs and adapter give the same
    mesh, bit for bit."""
    adapter: Optional[str] = None
    """``auto``, ``cpu``, ``gpu:N`` (the N-th GPU in PCI bus order) or part of an adapter name;
    default ``$GS2M_ADAPTER`` or auto."""
    workdir: Optional[str] = None
    """The work directory; default next to ``out`` (``<out stem>_gs2m/``) or ``./<input>_gs2m/``."""
    resume: bool = False
    """Continue an interrupted training from its checkpoint."""
    checkpoint_every: Optional[int] = None
    """Iterations between checkpoints; default a tenth of the run (at least 50)."""
    matcher: str = "auto"
    """SfM matching: ``auto``, ``exhaustive`` or ``sequential`` (video frames)."""
    sfm_threads: int = 1
    """Threads of structure from motion. 1 makes it repeatable (the same poses every run); more
    (0: every core) is faster on large photo sets, but COLMAP's multi-threaded steps then vary
    slightly from run to run."""
    min_registered: int = MIN_IMAGES
    """Fewest images SfM must register to go on."""
    quiet: bool = False
    """No progress bars, notices or summary (errors are still printed)."""
    verbose: bool = False
    """Show the libraries' own log (COLMAP) on the console; otherwise it goes to
    ``WORKDIR/sfm/colmap.log``, and its last lines are shown if a stage fails."""
    log_json: Optional[str] = None
    """Write machine-readable events, one JSON object a line, to this file (``-``: stdout)."""
    viewer: Optional[str] = None
    """Watch the training in the browser (:mod:`gs2m.viewer`, the ``gs2m[viewer]`` extra) at this
    ``[HOST:]PORT`` (``"8080"``: 127.0.0.1:8080); None: no viewer. It never changes the run."""
    train: dict = field(default_factory=dict)
    """Overrides of :class:`gs2m.TrainConfig` fields (``train.lr_means = 1e-4`` in a config file)."""


def preset_value(opts: ReconstructOptions, name: str) -> Any:
    """The option ``name`` (``iterations``, ``resolution``, ``max_gaussians``, ``materials``), else
    its preset's value."""
    value = getattr(opts, name)
    return PRESETS[opts.preset][name] if value is None else value


def train_config(opts: ReconstructOptions, cap: int) -> TrainConfig:
    """The run's TrainConfig: the preset's schedule scaled to the iterations, then ``opts.train``."""
    preset = PRESETS[opts.preset]
    iterations = opts.iterations or preset["iterations"]
    base = TrainConfig(init_points=preset["init_points"]).scaled(iterations)
    short = _SHORT_SCHEDULE if iterations < _SHORT_RUN else {}
    materials = {"materials": bool(preset_value(opts, "materials"))}
    if opts.lambda_ref is not None:
        materials["lambda_ref"] = opts.lambda_ref
    cfg = dataclasses.replace(base, seed=opts.seed, max_gaussians=cap, **{**short, **preset["train"], **materials})
    return dataclasses.replace(cfg, **opts.train) if opts.train else cfg


def resolve_options(options: dict) -> ReconstructOptions:
    """Keyword options to :class:`ReconstructOptions`, every value checked (InputError names the flag)."""
    names = {f.name for f in dataclasses.fields(ReconstructOptions)}
    bad = sorted(set(options) - names)
    if bad:
        raise InputError(f"reconstruct: unknown option {bad[0]!r}; valid options: {', '.join(sorted(names))}")
    opts = ReconstructOptions(**options)
    if opts.preset not in PRESETS:
        raise InputError(f"--preset must be one of {', '.join(PRESETS)}, got {opts.preset!r}")
    if opts.input_format not in _FORMATS:
        raise InputError(f"--input-format must be one of {', '.join(_FORMATS)}, got {opts.input_format!r}")
    for name, low in (("iterations", 1), ("max_gaussians", 1), ("resolution", 0), ("checkpoint_every", 1), ("min_registered", 2),
                      ("sfm_threads", 0)):
        value = getattr(opts, name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < low):
            raise InputError(f"--{name.replace('_', '-')} must be an integer >= {low}, got {value!r}")
    if opts.voxel_size is not None and not (opts.voxel_size > 0 and math.isfinite(opts.voxel_size)):
        raise InputError(f"--voxel-size must be a positive number, got {opts.voxel_size!r}")
    if opts.surface_opacity is not None:
        first_surface(opts.surface_opacity, "--surface-opacity")
    if opts.lambda_ref is not None and not (isinstance(opts.lambda_ref, (int, float)) and 0 <= opts.lambda_ref <= 2):
        raise InputError(f"--lambda-ref must be a number in [0, 2] (0.9–1.1 mirror-like, 0.6–0.9 semi-glossy), "
                         f"got {opts.lambda_ref!r}")
    bad_train = sorted(set(opts.train) - _train_fields())
    if bad_train:
        raise InputError(f"train option {bad_train[0]!r} is not a TrainConfig field")
    return opts


def _train_fields() -> set[str]:
    return {f.name for f in dataclasses.fields(TrainConfig)}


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
        if f.name in ("train", "workdir", *_PER_RUN):
            continue
        value = getattr(options, f.name)
        lines.append(f"# {f.name} = (automatic)" if value is None else f"{f.name} = {_toml_value(value)}")
    for key, value in (dataclasses.asdict(train) if train is not None else options.train).items():
        lines.append(f"train.{key} = {_toml_value(value)}")
    write_atomic(Path(path), "\n".join(lines) + "\n")


def read_toml(path: Path, what: str) -> dict:
    """Parse a TOML file; InputError names ``what`` (the flag or argument that gave it) and the fix."""
    try:
        import tomllib  # type: ignore[import-not-found]
    except ImportError:  # Python < 3.11
        try:
            import tomli as tomllib  # type: ignore[import-not-found, no-redef]
        except ImportError as err:
            raise InputError(f"{what} needs Python 3.11+ (tomllib) or `pip install tomli`") from err
    try:
        return tomllib.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{what} {path}: not a valid TOML file ({err}); fix the line it names") from err


def load_config(path: Union[str, Path]) -> dict:
    """Read a ``config.toml`` into a dict of :class:`ReconstructOptions` fields.

    Raises:
        InputError: the file is missing, not TOML, or has an unknown key (the valid ones are listed).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"--config {path} does not exist; check the path (a run's config is WORKDIR/config.toml)")
    data = read_toml(path, "--config")
    known = {f.name for f in dataclasses.fields(ReconstructOptions)} - set(_PER_RUN)
    train_fields = _train_fields()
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
