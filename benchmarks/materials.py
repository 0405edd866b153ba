"""Materials benchmark (issues 5 and 19): the reflective scene's objects, one row per variant and
object — median depth error (absolute and signed), the Chamfer distance of the mesh cropped to the
object, the learned roughness and metallic — with the training PSNR, the Gaussian count and the
iteration time, then issue 19's targets.

    python benchmarks/materials.py [--scene ../shared/scenes/shiny_courtyard_256] [--iterations 7000]
                                   [--downscale 1] [--ncc-scale S] [--init-points 100000] [--adapter cpu]
                                   [--lambda-ref 0.7] [--variant NAME:FIELD=VALUE[,FIELD=VALUE…]]
                                   [--only NAME …] [--checkpoints DIR]

Variants: "RGB only" (no geometric terms, no materials), "w/o BRDF" (no materials), "full" (GS-2M's
full model) and each ``--variant``: the full model with TrainConfig fields changed, e.g.
``--variant no-ncc:mv_ncc_weight=0``. ``--only`` runs some of them; with ``--checkpoints`` each
run continues where it stopped and a finished run is only evaluated, so variants trained in
separate commands can be tabled together.

The objects are from the connected components of ``gt_mesh.ply`` (the sphere is the roundest closed
one, the cube the most box-like, Suzanne the rest: her head and eyes); an object's Chamfer distance
is over the mesh's faces nearest to it; a Gaussian belongs to the object whose surface is nearest,
within 2 % of the scene's size, and an object's roughness (metallic) is the opacity-weighted median over its
Gaussians. Depth errors are over the test views' pixels whose true point is on the object
(signed > 0: the learned surface lies behind the true one, as where a mirror's reflections are
fitted by Gaussians inside it), of the depth the mesh fuses (``--surface-opacity``; 0 for the
blend's unbiased depth, what the tables before the first-surface extraction measured). A finished
run is re-evaluated at another ``--surface-opacity`` from its checkpoint without training. The
training PSNR is the PBR image's with materials, else the SH colour's. Not a test.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

import gs2m
from gs2m.mesh import SURFACE_OPACITY, first_surface
from geometry import depth_residuals
from timing import checkpoint_for, config_overrides, scene_parser, timed_training

# λ_ref of the full model here. GS-2M picks it per scene (its Shiny runs: 0.1–0.5; TrainConfig's
# default 0.9). Measured on shiny_courtyard at 128², 1500 iterations: 0.9 leaves every object rough
# (sphere / cube / Suzanne 0.96 / 0.90 / 0.88 at iteration 500), 0.7 separates them (0.10 / 0.93).
LAMBDA_REF = 0.7

# The method's variants (issue 19's table), as changes of the full model.
VARIANTS: dict[str, dict] = {"RGB only": {"geometry": False, "materials": False}, "w/o BRDF": {"materials": False},
                             "full": {}}


def read_splats(path: Path) -> dict[str, np.ndarray]:
    """The float properties of a gs2m splat PLY, by name."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    names = [line.split()[-1] for line in header.splitlines() if line.startswith("property")]
    count = int(next(line.split()[-1] for line in header.splitlines() if line.startswith("element vertex")))
    table = np.frombuffer(data[end:], np.float32, count * len(names)).reshape(count, len(names))
    return {n: table[:, i] for i, n in enumerate(names)}


@dataclasses.dataclass
class Objects:
    """The scene's objects by name, and what assigns points to them: a KD-tree of samples of each
    surface and the radius (2 % of the scene's size) within which a point belongs to the nearest."""

    meshes: dict[str, trimesh.Trimesh]
    radius: float
    trees: list[cKDTree]

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point, the index of the object whose surface is nearest, and that distance."""
        d = np.stack([tree.query(points)[0] for tree in self.trees], 1)
        return d.argmin(1), d.min(1)

    def owners(self, points: np.ndarray) -> np.ndarray:
        """Per point, the index of the object whose surface is nearest (within the radius), else −1."""
        k, d = self.nearest(points)
        return np.where(d < self.radius, k, -1)


def objects(gt: trimesh.Trimesh, floor: float | None = None) -> Objects:
    """The scene's three objects: the roundest closed component is the sphere, the most box-like
    closed one the cube, and every other component is Suzanne (her head and two eyes are three).
    With ``floor``, each object is cut to z > floor (what stands on the ground: its hidden base)."""
    parts = gt.split(only_watertight=False)
    closed = [m for m in parts if m.is_watertight]
    if len(closed) < 2:
        raise ValueError(f"gt_mesh.ply: expected a closed sphere and a closed cube, found {len(closed)} closed parts")

    def sphericity(m: trimesh.Trimesh) -> float:  # Wadell's: 1 for a ball, 0.81 for a cube
        return float(np.pi ** (1 / 3) * (6 * m.volume) ** (2 / 3) / m.area)

    sphere = max(closed, key=sphericity)
    cube = max((m for m in closed if m is not sphere), key=lambda m: m.volume / m.bounding_box_oriented.volume)
    rest = [m for m in parts if m is not sphere and m is not cube]
    meshes = {"sphere": sphere, "cube": cube, "suzanne": trimesh.util.concatenate(rest)}
    if floor is not None:
        meshes = {n: trimesh.Trimesh(*trimesh.intersections.slice_faces_plane(
            m.vertices, m.faces, plane_normal=[0.0, 0.0, 1.0], plane_origin=[0.0, 0.0, floor])[:2], process=False)
            for n, m in meshes.items()}
    trees = [cKDTree(trimesh.sample.sample_surface(m, 20_000, seed=0)[0]) for m in meshes.values()]
    return Objects(meshes, 0.02 * float(np.linalg.norm(gt.bounds[1] - gt.bounds[0])), trees)


def per_object_materials(trainer: gs2m.Trainer, objs: Objects) -> dict[str, dict[str, float]]:
    """Per object, the opacity-weighted median of the roughness and of the metallic the shading
    uses: the learned one with ``learn_metallic``, else GS-2M's 1 − roughness."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer.export_splats(Path(tmp) / "s.ply")
        s = read_splats(Path(tmp) / "s.ply")
    xyz = np.stack([s["x"], s["y"], s["z"]], 1)
    opacity = 1 / (1 + np.exp(-s["opacity"]))
    owner = objs.owners(xyz)
    out: dict[str, dict[str, float]] = {name: {} for name in objs.meshes}
    rough = 1 / (1 + np.exp(-s["roughness"]))
    metal = 1 / (1 + np.exp(-s["metallic"])) if trainer.config.learn_metallic else 1 - rough
    for channel, value in (("roughness", rough), ("metallic", metal)):
        for k, name in enumerate(objs.meshes):
            sel = (owner == k) & (opacity > 0.2)
            if sel.any():
                order = np.argsort(value[sel])
                w = np.cumsum(opacity[sel][order])
                out[name][channel] = float(value[sel][order][np.searchsorted(w, 0.5 * w[-1])])
    return out


def per_object_depth(trainer: gs2m.Trainer, test: gs2m.Dataset, scene: Path, downscale: int,
                     objs: Objects, surface_opacity: float = SURFACE_OPACITY) -> dict[str, tuple[float, float]]:
    """Per object: the median absolute and the median signed depth error on the test views, of
    the depth the mesh fuses (the first surface at ``surface_opacity``; 0: the blend's)."""
    residuals, points = depth_residuals(trainer, test, scene, downscale, first_surface(surface_opacity))
    owner = objs.owners(points)
    return {name: (float(np.median(np.abs(residuals[owner == k]))), float(np.median(residuals[owner == k])))
            for k, name in enumerate(objs.meshes) if (owner == k).any()}


def object_chamfers(mesh: trimesh.Trimesh, objs: Objects, samples: int = 20_000) -> dict[str, float]:
    """Per object, the Chamfer distance between its surface and the faces of ``mesh`` nearest to it
    (of all the objects): one object's error in a mesh of several, where objects nearly touch (the
    cube and Suzanne: 3 mm). NaN where no face is nearest to an object."""
    owner, _ = objs.nearest(mesh.triangles_center)
    out = {}
    for k, (name, reference) in enumerate(objs.meshes.items()):
        faces = mesh.faces[owner == k]
        out[name] = (float(gs2m.evaluate(trimesh.Trimesh(mesh.vertices, faces, process=False), reference,
                                         samples=samples)["chamfer"]) if len(faces) else float("nan"))
    return out


def per_object_chamfer(trainer: gs2m.Trainer, objs: Objects, surface_opacity: float = SURFACE_OPACITY
                       ) -> dict[str, float]:
    try:
        mesh = gs2m.extract_mesh(trainer, surface_opacity=surface_opacity)
    except gs2m.errors.InputError as err:  # too short a run to have a surface
        print(f"  no mesh: {err}")
        return {name: float("nan") for name in objs.meshes}
    return object_chamfers(mesh, objs)


@dataclasses.dataclass
class Row:
    """One variant's measurements."""

    ms: float  # median iteration time in the geometry / material stage
    gaussians: int
    psnr: float  # training views
    depth: dict[str, tuple[float, float]]
    chamfer: dict[str, float]
    materials: dict[str, dict[str, float]]

    def table(self, name: str) -> list[str]:
        lines = [f"{name}: {self.ms:.0f} ms/it, {self.gaussians} Gaussians, train PSNR {self.psnr:.2f} dB"]
        for obj, (abs_e, e) in self.depth.items():
            mat = "".join(f", {k} {v:.3f}" for k, v in self.materials.get(obj, {}).items())
            lines.append(f"  {obj:8s} depth |e| {abs_e:.4f} (e {e:+.4f}), Chamfer {self.chamfer[obj]:.4f}{mat}")
        return lines


def targets(name: str, row: Row, rows: dict[str, Row], truth: dict[str, dict[str, float]]) -> list[str]:
    """Issue 19's targets for a materials variant, against the method's rows where they ran; the
    roughness order is the scene's (``truth``)."""
    d, c = row.depth, row.chamfer
    out = [f"{name}: sphere |e| {d['sphere'][0]:.4f} ≤ 2× cube's {d['cube'][0]:.4f}: {d['sphere'][0] <= 2 * d['cube'][0]}",
           f"{name}: sphere Chamfer {c['sphere']:.4f} ≤ 1.5× cube's {c['cube']:.4f}: {c['sphere'] <= 1.5 * c['cube']}"]
    rough = {k: v.get("roughness", float("nan")) for k, v in row.materials.items()}
    if len(rough) == 3 and len(truth) == 3:
        order = sorted(truth, key=lambda k: truth[k]["roughness"])
        ok = all(rough[a] < rough[b] for a, b in zip(order, order[1:]))
        out.append(f"{name}: roughness " + " < ".join(f"{k} {rough[k]:.3f}" for k in order) + f" (the truth's order): {ok}")
    if "w/o BRDF" in rows:
        base = rows["w/o BRDF"]
        out.append(f"{name}: sphere Chamfer {c['sphere']:.4f} ≥ 30 % below w/o BRDF's {base.chamfer['sphere']:.4f}: "
                   f"{c['sphere'] <= 0.7 * base.chamfer['sphere']}")
        out.append(f"{name}: train PSNR {row.psnr:.2f} within 1 dB of w/o BRDF's {base.psnr:.2f}: "
                   f"{row.psnr >= base.psnr - 1.0}")
    if name != "full" and "full" in rows:
        ref = rows["full"]
        worse = [f"{obj} {what}" for obj in ("cube", "suzanne")
                 for what, new, old in (("depth", d[obj][0], ref.depth[obj][0]), ("Chamfer", c[obj], ref.chamfer[obj]))
                 if new > 1.1 * old]
        out.append(f"{name}: matte objects within 10 % of the full model's: {not worse}"
                   + (f" (worse: {', '.join(worse)})" if worse else ""))
    return out


def true_materials(scene: Path) -> dict[str, dict[str, float]]:
    """The rendered scene's roughness and metallic per object (``scene.json``), by object kind."""
    path = scene / "scene.json"
    found = json.loads(path.read_text()).get("objects", {}) if path.exists() else {}
    return {kind: {k: v for k, v in mat.items() if k in ("roughness", "metallic")}
            for name, mat in found.items() for kind in ("sphere", "cube", "suzanne") if kind in name}


def metallic_targets(name: str, row: Row, truth: dict[str, dict[str, float]]) -> list[str]:
    """Issue 19's learned-metallic targets where the truth has a metal and a dielectric: metallic
    > 0.7 on each metal, < 0.3 on each dielectric."""
    out = []
    for obj, mat in truth.items():
        got = row.materials.get(obj, {}).get("metallic", float("nan"))
        metal = mat.get("metallic", 0.0) >= 0.5
        ok = got > 0.7 if metal else got < 0.3
        out.append(f"{name}: {obj} metallic {got:.3f} {'> 0.7' if metal else '< 0.3'} "
                   f"(truth {mat.get('metallic', 0.0):.1f}, roughness {mat.get('roughness', float('nan')):.2f}): {ok}")
    return out


def main() -> None:
    p = scene_parser(__doc__)
    p.add_argument("--lambda-ref", type=float, default=LAMBDA_REF)
    p.add_argument("--variant", action="append", default=[], metavar="NAME:FIELD=VALUE[,...]",
                   help="an experiment: the full model with these TrainConfig fields (after scaling)")
    p.add_argument("--only", action="append", default=None, metavar="NAME", help="run only these variants")
    p.add_argument("--surface-opacity", type=float, default=SURFACE_OPACITY,
                   help="the depth of the mesh and of the depth errors: the first surface at this opacity "
                        "(0: the blend's unbiased depth, GS-2M's)")
    a = p.parse_args()
    data = gs2m.load_dataset(a.scene, split="train", downscale=a.downscale, ncc_scale=a.ncc_scale)
    test = gs2m.load_dataset(a.scene, split="test", downscale=a.downscale)
    objs = objects(trimesh.load(a.scene / "gt_mesh.ply", process=False))
    base = gs2m.TrainConfig(init_points=a.init_points, lambda_ref=a.lambda_ref).scaled(a.iterations)
    variants = dict(VARIANTS)
    for spec in a.variant:
        name, _, fields = spec.partition(":")
        try:
            variants[name] = config_overrides(base, fields.split(",") if fields else [])
        except ValueError as err:
            p.error(f"--variant {err}")
    unknown = set(a.only or ()) - set(variants)
    if unknown:
        p.error(f"--only: no variant {sorted(unknown)} (have {list(variants)})")
    stage = base.material_from_iter
    print(f"{a.scene.name} at {data.cameras[0].width}×{data.cameras[0].height}, {a.iterations} iterations "
          f"(geometry and materials from {stage}), {len(data.cameras)} views, adapter {gs2m.adapter_info(a.adapter)['name']}")
    rows: dict[str, Row] = {}
    for name, overrides in variants.items():
        if a.only and name not in a.only:
            continue
        cfg = dataclasses.replace(base, **overrides)
        trainer, times = timed_training(data, cfg, a.adapter, checkpoint_for(a, name, overrides))
        late = 1e3 * float(np.median(times[stage:])) if len(times) > stage else float("nan")
        rows[name] = Row(late, trainer.num_gaussians, gs2m.evaluate_views(trainer, data)["psnr"],
                         per_object_depth(trainer, test, a.scene, a.downscale, objs, a.surface_opacity),
                         per_object_chamfer(trainer, objs, a.surface_opacity),
                         per_object_materials(trainer, objs) if cfg.materials else {})
        print("\n".join(rows[name].table(name + (f" {overrides}" if name not in VARIANTS else ""))), flush=True)
    if "full" in rows and "w/o BRDF" in rows:
        print(f"iteration time full / w/o BRDF: {rows['full'].ms / rows['w/o BRDF'].ms:.2f}× (target ≤ 1.6×)")
    print("targets (issue 19):")
    truth = true_materials(a.scene)
    for name, row in rows.items():
        if name in ("full",) or name not in VARIANTS:
            print("\n".join("  " + line for line in targets(name, row, rows, truth) + metallic_targets(name, row, truth)))


if __name__ == "__main__":
    main()
