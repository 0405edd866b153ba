"""The ``gs2m`` command line."""

from __future__ import annotations

import argparse
import sys
from enum import IntEnum
from typing import Optional, Sequence

from .errors import AdapterError, DeviceLostError, InputError, MissingDependencyError

__all__ = ["main", "build_parser", "add_options", "options_from_args", "Exit"]


class Exit(IntEnum):
    """Exit codes of every ``gs2m`` command (scripts and ``gs2m batch`` branch on them)."""

    DONE = 0
    INTERNAL = 1  #: a bug in gs2m: please report it with the work directory's report.json
    INPUT = 2  #: bad input: the message names the file or option and the fix
    ADAPTER = 3  #: no GPU adapter
    MEMORY = 4  #: out of (GPU) memory: the message names the option to lower
    DEVICE_LOST = 5  #: the GPU device was lost (driver reset or hang): re-run with --resume
    SOME_FAILED = 6  #: gs2m batch: some objects failed (the others finished): see OUT/summary.md
    MISSING_EXTRA = 7  #: an optional dependency is not installed: the message names the pip install
    INTERRUPTED = 130  #: Ctrl-C: re-run with --resume


_EXIT_HELP = ("Exit codes: 0 done, 1 internal error (a bug), 2 bad input, 3 no GPU adapter, 4 out of memory, "
              "5 GPU device lost, 6 some objects failed (batch), 7 optional dependency missing, 130 interrupted.")


_ADAPTER_HELP = "auto, cpu, gpu:N (the N-th GPU in PCI bus order) or part of an adapter name (default: $GS2M_ADAPTER or auto)"


def _exit_code(err: BaseException) -> tuple[Exit, str]:
    """The exit code of a failure and the line that tells the user about it."""
    if isinstance(err, KeyboardInterrupt):
        return Exit.INTERRUPTED, ("gs2m: interrupted; the checkpoint (if training had started) is in the work "
                                  "directory; re-run the same command with --resume to continue")
    if isinstance(err, InputError):  # SfmError included
        return Exit.INPUT, f"gs2m: error: {err}"
    if isinstance(err, MissingDependencyError):
        return Exit.MISSING_EXTRA, f"gs2m: error: {err}"
    if isinstance(err, AdapterError):
        return Exit.ADAPTER, f"gs2m: error: {err}"
    if isinstance(err, MemoryError):  # GpuMemoryError included
        return Exit.MEMORY, f"gs2m: error: out of memory: {err}"
    if isinstance(err, DeviceLostError):
        return Exit.DEVICE_LOST, (f"gs2m: error: {err}. The last checkpoint is in the work directory: re-run the "
                                  "same command with --resume")
    return Exit.INTERNAL, (f"gs2m: internal error: {type(err).__name__}: {err}. This is a bug in gs2m; please "
                           "report it with the command and the work directory's report.json")


def _devices(args: argparse.Namespace) -> int:
    from .devices import adapter_info, list_adapters

    adapters = list_adapters()
    if not adapters:
        print(
            "no GPU adapter found on Vulkan/Metal/DX12. For the CPU fallback install Mesa's lavapipe: "
            "apt-get install mesa-vulkan-drivers libvulkan1",
            file=sys.stderr,
        )
        return Exit.ADAPTER
    for a in adapters:
        print(f"{a['name']}  [{a['backend']}, {a['device_type']}]  driver: {a['driver'] or '-'}")
        if a["features_available"]:
            print(f"    optional features: {', '.join(a['features_available'])}")
    chosen = adapter_info(args.adapter)
    print(f"gs2m uses: {chosen['name']} ({chosen['backend']})")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .mesh import evaluate
    from .metrics import DtuProtocol

    for what, path in (("mesh", args.mesh), ("--gt", args.gt)):
        if not Path(path).is_file():
            raise InputError(f"{what} file {path} does not exist; check the path")
    if (args.dtu_obs_mask is None) != (args.dtu_plane is None):
        raise InputError("the DTU protocol needs both --dtu-obs-mask ObsMask{scan}_10.mat and "
                         "--dtu-plane Plane{scan}.mat")
    dtu = None if args.dtu_obs_mask is None else DtuProtocol(args.dtu_obs_mask, args.dtu_plane)
    r = evaluate(args.mesh, args.gt, threshold=args.threshold, samples=args.samples, dtu=dtu)
    keys = ["accuracy", "completeness", "chamfer", "precision", "recall", "f1", "threshold"]
    if dtu is not None:
        keys[2:3] = ["overall"]
        keys += ["num_points", "num_gt_points", "accuracy_outliers", "completeness_outliers"]
    print(f"{'metric':<22}{'value':>14}")
    for key in keys:
        value = r[key]
        print(f"{key:<22}{value:>14d}" if isinstance(value, int) else f"{key:<22}{value:>14.6f}")
    return 0


#: The ReconstructOptions fields :func:`add_options` has a flag for (``--config`` aside).
_OPTIONS = ("preset", "input_format", "iterations", "resolution", "max_gaussians", "masks", "voxel_size",
            "surface_opacity", "materials",
            "lambda_ref", "seed", "adapter", "checkpoint_every", "matcher", "sfm_threads", "glb")


def options_from_args(args: argparse.Namespace) -> dict:
    """The ReconstructOptions that ``--config`` and the flags of :func:`add_options` give (a flag wins)."""
    from .options import load_config

    options: dict = load_config(args.config) if args.config else {}
    options.update({key: getattr(args, key) for key in _OPTIONS if getattr(args, key) is not None})
    return options


def _reconstruct(args: argparse.Namespace) -> int:
    from .reconstruct import reconstruct

    options = options_from_args(args)
    for key in ("workdir", "log_json", "viewer"):
        value = getattr(args, key)
        if value is not None:
            options[key] = value
    options["resume"] = bool(args.resume)
    options["quiet"] = bool(args.quiet)
    options["verbose"] = bool(args.verbose)
    reconstruct(args.input, args.out, **options)
    return 0


def _add_reconstruct(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    rc = sub.add_parser(
        "reconstruct",
        help="photos (or a COLMAP / NeRF / DTU dataset) to a coloured mesh: sfm, train, extract, export",
        description="Reconstruct a triangle mesh from photos with Gaussian splatting. Stages: sfm (pycolmap) -> "
        "train -> extract (TSDF fusion) -> export. The work directory keeps every stage's output; a re-run skips "
        "finished stages. " + _EXIT_HELP,
    )
    rc.add_argument("input", help="folder of photos, COLMAP workspace, NeRF transforms folder or DTU folder")
    rc.add_argument("--out", default=None, help="the mesh (.ply) or a folder for it (default: only in the work directory)")
    rc.add_argument("--workdir", default=None, help="work directory (default: <out stem>_gs2m next to --out)")
    rc.add_argument("--resume", action="store_true", help="continue an interrupted training from its checkpoint")
    add_options(rc)
    rc.add_argument("--quiet", action="store_true", help="no progress bars, notices or summary")
    rc.add_argument("--verbose", action="store_true",
                    help="show COLMAP's own log on the console (default: WORKDIR/sfm/colmap.log, shown on failure)")
    rc.add_argument("--log-json", default=None, metavar="FILE", help="write JSON events (one a line) to FILE ('-': stdout)")
    rc.add_argument("--viewer", nargs="?", const="8080", default=None, metavar="[HOST:]PORT",
                    help="watch the training in the browser (gs2m[viewer]) at 127.0.0.1:8080, or at [HOST:]PORT")
    rc.set_defaults(run=_reconstruct)


def add_options(parser: argparse.ArgumentParser) -> None:
    """The reconstruction flags ``reconstruct`` and ``batch`` share (read back by :func:`options_from_args`)."""
    parser.add_argument("--preset", choices=("fast", "default", "quality"), default=None,
                        help="fast (minutes on a CPU), default (7000 iterations) or quality (30000); default: default")
    parser.add_argument("--input-format", choices=("auto", "images", "colmap", "nerf", "dtu"), default=None,
                        help="force the input kind (default: detected)")
    parser.add_argument("--iterations", type=int, default=None, help="training iterations in total (default: from the preset)")
    parser.add_argument("--resolution", type=int, default=None,
                        help="long side of the working images; larger photos are downscaled (default 1600; 0: full size)")
    parser.add_argument("--max-gaussians", type=int, default=None, help="cap on the number of Gaussians (memory)")
    parser.add_argument("--masks", default=None, help="folder of masks <image stem>.png, white = object (default: the alpha)")
    parser.add_argument("--voxel-size", type=float, default=None,
                        help="TSDF voxel size in scene units (default: one pixel at the median depth, at least the volume / 512)")
    parser.add_argument("--surface-opacity", type=float, default=None,
                        help="the mesh's depth: each pixel's first surface, where the accumulated opacity reaches this "
                             "(0..0.5, default 0.3; 0: GS-2M's unbiased depth of the whole blend)")
    parser.add_argument("--glb", action=argparse.BooleanOptionalAction, default=None,
                        help="also write the mesh as a textured glTF 2.0 asset next to the PLY (default: on)")
    parser.add_argument("--materials", action=argparse.BooleanOptionalAction, default=None,
                        help="GS-2M materials: albedo/roughness under a learned light (default: on, except --preset fast)")
    parser.add_argument("--lambda-ref", type=float, default=None,
                        help="roughness supervision threshold: 0.9-1.1 mirror-like, 0.6-0.9 semi-glossy, >=1 diffuse (default 0.9)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of structure from motion and training: the same seed gives the same mesh (default 0)")
    parser.add_argument("--adapter", default=None, help=_ADAPTER_HELP)
    parser.add_argument("--checkpoint-every", type=int, default=None, help="iterations between checkpoints (default: a tenth)")
    parser.add_argument("--matcher", choices=("auto", "exhaustive", "sequential"), default=None, help="SfM feature matching")
    parser.add_argument("--sfm-threads", type=int, default=None,
                        help="threads of structure from motion: 1 (default) is repeatable run to run; 0 uses every core, "
                             "faster on large photo sets but the poses vary slightly between runs")
    parser.add_argument("--config", default=None, help="a config.toml (flat key = value; train.<field> for TrainConfig)")


def build_parser() -> argparse.ArgumentParser:
    """The ``gs2m`` parser with every subcommand (``docs/cli.md`` is generated from it)."""
    parser = argparse.ArgumentParser(prog="gs2m", description="Photos of an object to a mesh with materials (GS-2M).",
                                     epilog=_EXIT_HELP)
    sub = parser.add_subparsers(dest="command", required=True)
    devices = sub.add_parser("devices", help="list the GPU adapters gs2m can use")
    devices.add_argument("--adapter", default=None, help=_ADAPTER_HELP)
    devices.set_defaults(run=_devices)
    ev = sub.add_parser(
        "evaluate", help="Chamfer distance and F1 of a mesh against a reference mesh, or DTU's protocol",
        description="Chamfer distance and F1 of a mesh against a reference mesh. With --dtu-obs-mask and "
        "--dtu-plane: the DTU MVS 2014 evaluation as DTUeval-python runs it (accuracy, completeness, overall in "
        "mm; --gt is stl{scan:03}_total.ply and the mesh must be in DTU's world frame).",
    )
    ev.add_argument("mesh", help="the evaluated mesh (PLY, OBJ, ...); with the DTU files also a PLY of points")
    ev.add_argument("--gt", required=True, help="the reference mesh; with the DTU files, Points/stl/stl{scan:03}_total.ply")
    ev.add_argument("--dtu-obs-mask", default=None, metavar="MAT",
                    help="DTU's ObsMask/ObsMask{scan}_10.mat: evaluate with the DTU protocol (needs --dtu-plane)")
    ev.add_argument("--dtu-plane", default=None, metavar="MAT", help="DTU's ObsMask/Plane{scan}.mat (ground plane)")
    ev.add_argument("--threshold", type=float, default=None, help="F1 distance (default: 0.5%% of the reference's bounding-box diagonal)")
    ev.add_argument("--samples", type=int, default=200_000, help="points sampled on each mesh (default 200000; not used by the DTU protocol)")
    ev.set_defaults(run=_evaluate)
    _add_reconstruct(sub)
    from .batch import add_parser as add_batch_parser  # here: batch.py imports this module

    add_batch_parser(sub)
    from .viewer import add_parser as add_view_parser

    add_view_parser(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``gs2m`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (KeyboardInterrupt, Exception) as err:
        code, message = _exit_code(err)
        print(message, file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
