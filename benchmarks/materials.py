"""Materials benchmark (issue 5): the full model vs "w/o BRDF" on a reflective scene at the same
iteration count — the learned roughness per object, the mesh's Chamfer distance on the gold
sphere, and the iteration-time ratio (target: sphere roughness < 0.3, cube > 0.5, a lower sphere
Chamfer with materials, full iteration ≤ 1.6× a w/o-BRDF one).

    python benchmarks/materials.py [--scene ../shared/scenes/shiny_courtyard_256] [--iterations 7000]
                                   [--downscale 1] [--ncc-scale S] [--init-points 100000] [--adapter cpu]
                                   [--lambda-ref 0.7] [--only full|"w/o BRDF"] [--checkpoints DIR]

The objects are the connected components of ``gt_mesh.ply`` (the sphere is the roundest); a
Gaussian belongs to the object whose surface is nearest, within 2 % of the scene's size, and the
object's roughness is the opacity-weighted median over its Gaussians. Not a test.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

import gs2m
from geometry import depth_residuals
from timing import checkpoint_for, scene_parser, timed_training


# λ_ref of the full model here. GS-2M picks it per scene (its Shiny runs: 0.1–0.5; TrainConfig's
# default 0.9). Measured on shiny_courtyard at 128², 1500 iterations: 0.9 leaves every object rough
# (sphere / cube / Suzanne 0.96 / 0.90 / 0.88 at iteration 500), 0.7 separates them (0.10 / 0.93).
LAMBDA_REF = 0.7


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

    def owners(self, points: np.ndarray) -> np.ndarray:
        """Per point, the index of the object whose surface is nearest (within the radius), else −1."""
        d = np.stack([tree.query(points)[0] for tree in self.trees], 1)
        return np.where(d.min(1) < self.radius, d.argmin(1), -1)


def objects(gt: trimesh.Trimesh) -> Objects:
    """The scene's three objects: the roundest component is the sphere, the most box-like the cube."""
    parts = sorted(gt.split(only_watertight=False), key=lambda m: -len(m.faces))[:3]

    def sphericity(m: trimesh.Trimesh) -> float:
        r = np.linalg.norm(m.vertices - m.vertices.mean(0), axis=1)
        return float(r.std() / r.mean())

    def boxiness(m: trimesh.Trimesh) -> float:
        return float(m.volume / m.bounding_box_oriented.volume) if m.is_watertight else abs(m.area / m.bounding_box_oriented.area)

    sphere = min(parts, key=sphericity)
    rest = [p for p in parts if p is not sphere]
    cube = max(rest, key=boxiness)
    meshes = {"sphere": sphere, "cube": cube, "suzanne": next(p for p in rest if p is not cube)}
    trees = [cKDTree(trimesh.sample.sample_surface(m, 20_000, seed=0)[0]) for m in meshes.values()]
    return Objects(meshes, 0.02 * float(np.linalg.norm(gt.bounds[1] - gt.bounds[0])), trees)


def per_object_roughness(trainer: gs2m.Trainer, objs: Objects) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        trainer.export_splats(Path(tmp) / "s.ply")
        s = read_splats(Path(tmp) / "s.ply")
    xyz = np.stack([s["x"], s["y"], s["z"]], 1)
    opacity = 1 / (1 + np.exp(-s["opacity"]))
    rough = 1 / (1 + np.exp(-s["roughness"]))
    owner = objs.owners(xyz)
    out = {}
    for k, name in enumerate(objs.meshes):
        sel = (owner == k) & (opacity > 0.2)
        if not sel.any():
            out[name] = float("nan")
            continue
        order = np.argsort(rough[sel])
        w = np.cumsum(opacity[sel][order])
        out[name] = float(rough[sel][order][np.searchsorted(w, 0.5 * w[-1])])
    return out


def per_object_depth(trainer: gs2m.Trainer, test: gs2m.Dataset, scene: Path, downscale: int,
                     objs: Objects) -> dict[str, tuple[float, float]]:
    """Per object: the median absolute and the median signed depth error on the test views (signed
    > 0: the learned surface lies behind the true one, as where a mirror's reflections are fitted
    by Gaussians inside it). A pixel belongs to the object whose surface its true point is on."""
    residuals, points = depth_residuals(trainer, test, scene, downscale)
    owner = objs.owners(points)
    return {name: (float(np.median(np.abs(residuals[owner == k]))), float(np.median(residuals[owner == k])))
            for k, name in enumerate(objs.meshes) if (owner == k).any()}


def cropped_chamfer(mesh: trimesh.Trimesh, reference: trimesh.Trimesh, samples: int = 20_000) -> float:
    """Chamfer distance of ``mesh`` cropped to ``reference``'s box (padded by 10 % of its longest
    side) to ``reference``: one object's error in a mesh of several (NaN when nothing is left)."""
    lo, hi = reference.bounds
    pad = 0.1 * (hi - lo).max()
    inside = np.all((mesh.vertices > lo - pad) & (mesh.vertices < hi + pad), axis=1)
    faces = mesh.faces[inside[mesh.faces].all(1)]
    if len(faces) == 0:
        return float("nan")
    crop = trimesh.Trimesh(mesh.vertices, faces, process=False)
    return float(gs2m.evaluate(crop, reference, samples=samples)["chamfer"])


def sphere_chamfer(trainer: gs2m.Trainer, sphere: trimesh.Trimesh) -> float:
    try:
        mesh = gs2m.extract_mesh(trainer)
    except gs2m.errors.InputError as err:  # too short a run to have a surface
        print(f"  no mesh: {err}")
        return float("nan")
    return cropped_chamfer(mesh, sphere)


def main() -> None:
    p = scene_parser(__doc__)
    p.add_argument("--lambda-ref", type=float, default=LAMBDA_REF)
    p.add_argument("--only", choices=("full", "w/o BRDF"), default=None, help="run one variant (no ratio)")
    a = p.parse_args()
    data = gs2m.load_dataset(a.scene, split="train", downscale=a.downscale, ncc_scale=a.ncc_scale)
    test = gs2m.load_dataset(a.scene, split="test", downscale=a.downscale)
    objs = objects(trimesh.load(a.scene / "gt_mesh.ply", process=False))
    base = gs2m.TrainConfig(init_points=a.init_points, lambda_ref=a.lambda_ref).scaled(a.iterations)
    stage = base.material_from_iter
    print(f"{a.scene.name} at {data.cameras[0].width}×{data.cameras[0].height}, {a.iterations} iterations "
          f"(geometry and materials from {stage}), {len(data.cameras)} views, adapter {gs2m.adapter_info(a.adapter)['name']}")
    rows = {}
    for name, materials in (("w/o BRDF", False), ("full", True)):
        if a.only not in (None, name):
            continue
        trainer, times = timed_training(data, dataclasses.replace(base, materials=materials), a.adapter,
                                        checkpoint_for(a, name))
        late = 1e3 * float(np.median(times[stage:])) if len(times) > stage else float("nan")
        rough = per_object_roughness(trainer, objs) if materials else {}
        rows[name] = (late, rough, sphere_chamfer(trainer, objs.meshes["sphere"]), trainer.num_gaussians)
        r = ", ".join(f"{k} {v:.3f}" for k, v in rough.items())
        depth = per_object_depth(trainer, test, a.scene, a.downscale, objs)
        d = ", ".join(f"{k} {abs_e:.4f} ({e:+.4f})" for k, (abs_e, e) in depth.items())
        print(f"{name:9s}: {late:8.1f} ms/it after {stage}, {trainer.num_gaussians} Gaussians, "
              f"sphere Chamfer {rows[name][2]:.4f}" + (f", roughness {r}" if r else "")
              + f", depth error |e| (signed e) {d}", flush=True)
    if a.only:
        return
    ratio = rows["full"][0] / rows["w/o BRDF"][0]
    print(f"iteration time full / w/o BRDF: {ratio:.2f}× (target ≤ 1.6×)")
    rough = rows["full"][1]
    print(f"targets: sphere roughness {rough['sphere']:.3f} < 0.3: {rough['sphere'] < 0.3}; "
          f"cube {rough['cube']:.3f} > 0.5: {rough['cube'] > 0.5}; "
          f"sphere Chamfer {rows['full'][2]:.4f} < {rows['w/o BRDF'][2]:.4f}: {rows['full'][2] < rows['w/o BRDF'][2]}")


if __name__ == "__main__":
    main()
