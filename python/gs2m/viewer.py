"""``gs2m view``: the result in the browser — Gaussians, mesh, cameras with their photos, per-view
maps — and the same viewer live during ``gs2m reconstruct --viewer``.

A local web server (`viser <https://viser.studio>`_, the optional extra ``gs2m[viewer]``; tested
with viser 1.1) bound to 127.0.0.1 unless told otherwise. It shows, each with a toggle:

- the Gaussians of ``splats.ply`` (viser's splat renderer: centre, covariance from scale and
  rotation, the SH DC colour, opacity);
- the mesh (``mesh.glb`` with its textures when it exists, else ``mesh.ply``);
- the cameras of ``cameras/`` (COLMAP text model) as frusta with their photos; a click on one
  shows its maps from ``maps/<view>/`` (render, depth, normal, albedo, roughness, ...) and offers
  to look through it.

Live (:class:`LiveView`), the Gaussians are read back from the trainer every few iterations while a
browser is connected (subsampled above :data:`MAX_LIVE_GAUSSIANS`), with the iteration, the ETA and
the loss curve. Reading is a copy on the GPU: it changes nothing in the run.
"""

from __future__ import annotations

import contextlib
import io
import math
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Sequence, Union

import numpy as np

from .cameras import Camera
from .errors import InputError, MissingDependencyError

if TYPE_CHECKING:
    from .training import Trainer

__all__ = ["Viewer", "LiveView", "Scene", "load_scene", "read_splats", "read_cameras", "is_splat_ply", "splat_arrays",
           "parse_address", "address_lines", "add_parser"]

#: The viser versions gs2m is tested with (pyproject.toml's ``viewer`` extra says the same).
VISER_RANGE = ">=1.1,<2"
#: Gaussians sent to the browser in a live update at most: viser's WebGL sorter stays interactive
#: there, and the read-back and transfer stay a small share of a training step.
MAX_LIVE_GAUSSIANS = 200_000
#: Long side of the photos on the frusta (pixels): enough to recognise a view, light to send.
THUMBNAIL = 256
#: The per-view maps shown for a clicked camera, in this order, when the extract stage wrote them.
MAPS = ("render", "depth", "normal", "albedo", "roughness", "metallic", "diffuse", "specular")
_SH_C0 = 0.28209479177387814


def _viser() -> Any:
    """The viser module, or a MissingDependencyError saying how to install it."""
    try:
        import viser
    except ImportError as err:
        raise MissingDependencyError(f"the viewer needs viser: pip install 'gs2m[viewer]' (viser{VISER_RANGE})") from err
    return viser


# --------------------------------------------------------------------------- loading


def _rotations(quats: np.ndarray) -> np.ndarray:
    """``(N, 4)`` quaternions (w, x, y, z; any length) to ``(N, 3, 3)`` rotation matrices."""
    q = np.asarray(quats, np.float64)
    w, x, y, z = (q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def splat_arrays(raw: dict) -> dict:
    """Raw Gaussian parameters (``Trainer.gaussians()`` or :func:`read_splats`) to what a splat
    renderer draws.

    Args:
        raw: **means** ``(N, 3)``, **quats** ``(N, 4)`` (w, x, y, z, not normalised),
            **log_scales** ``(N, 3)``, **logits** ``(N,)`` (opacity before the sigmoid) and
            **sh_dc** ``(N, 3)``.

    Returns:
        dict with **centers** ``(N, 3)``, **covariances** ``(N, 3, 3)`` (R diag(s²) Rᵀ),
        **rgbs** ``(N, 3)`` in [0, 1] (0.5 + C0 · DC, as the renderer) and **opacities** ``(N, 1)``,
        all float32.
    """
    R = _rotations(raw["quats"])
    s2 = np.exp(2.0 * np.asarray(raw["log_scales"], np.float64))
    cov = np.einsum("nij,nj,nkj->nik", R, s2, R)
    return {
        "centers": np.asarray(raw["means"], np.float32),
        "covariances": cov.astype(np.float32),
        "rgbs": np.clip(0.5 + _SH_C0 * np.asarray(raw["sh_dc"], np.float32), 0.0, 1.0),
        "opacities": (1.0 / (1.0 + np.exp(-np.asarray(raw["logits"], np.float64)))).astype(np.float32)[:, None],
    }


_PLY_TYPES = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1", "uint8": "u1",
              "char": "i1", "int8": "i1", "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
              "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4"}


def _ply_header(path: Path) -> tuple[str, int]:
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' ... 'end_header')")
    return head[:end].decode("ascii", "replace"), end + len(b"end_header\n")


def is_splat_ply(path: Union[str, Path]) -> bool:
    """Whether ``path`` is a PLY of Gaussians (INRIA layout: ``f_dc_0``, ``scale_0``, ``rot_0``)."""
    header, _ = _ply_header(Path(path))
    names = {line.split()[-1] for line in header.splitlines() if line.startswith("property")}
    return {"f_dc_0", "scale_0", "rot_0", "opacity"} <= names


def read_splats(path: Union[str, Path]) -> dict:
    """Read an INRIA 3DGS ``.ply`` (gs2m's ``splats.ply``, or another trainer's; binary little-endian).

    Returns:
        The raw parameters as :func:`splat_arrays` takes them (float32).

    Raises:
        InputError: not a binary little-endian PLY with the INRIA splat properties.
    """
    path = Path(path)
    header, start = _ply_header(path)
    if "format binary_little_endian" not in header:
        raise InputError(f"{path}: only binary little-endian splat PLY files are supported")
    count, props, in_vertex = 0, [], False
    for line in header.splitlines():
        words = line.split()
        if words[:1] == ["element"]:
            in_vertex = words[1] == "vertex"
            count = int(words[2]) if in_vertex else count
        elif words[:1] == ["property"] and in_vertex:
            if words[1] == "list" or words[1] not in _PLY_TYPES:
                raise InputError(f"{path}: unexpected vertex property {' '.join(words[1:])!r} in a splat PLY")
            props.append((words[2], "<" + _PLY_TYPES[words[1]]))
    names = [p[0] for p in props]
    want = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", *(f"scale_{i}" for i in range(3)),
            *(f"rot_{i}" for i in range(4))]
    missing = [n for n in want if n not in names]
    if missing:
        raise InputError(f"{path}: not a Gaussian splat PLY (INRIA layout); missing {', '.join(missing)}")
    v = np.fromfile(path, dtype=np.dtype(props), count=count, offset=start)
    if len(v) != count:
        raise InputError(f"{path}: truncated ({len(v)} of {count} Gaussians)")

    def cols(*keys: str) -> np.ndarray:
        return np.stack([v[k].astype(np.float32) for k in keys], axis=-1)

    return {"means": cols("x", "y", "z"), "quats": cols("rot_0", "rot_1", "rot_2", "rot_3"),
            "log_scales": cols("scale_0", "scale_1", "scale_2"), "logits": v["opacity"].astype(np.float32),
            "sh_dc": cols("f_dc_0", "f_dc_1", "f_dc_2")}


def read_cameras(folder: Union[str, Path]) -> list[Camera]:
    """The cameras of a COLMAP text model (``cameras.txt`` + ``images.txt``, PINHOLE or
    SIMPLE_PINHOLE, as gs2m writes them in ``WORKDIR/cameras/``)."""
    folder = Path(folder)
    intrinsics = {}
    for line in (folder / "cameras.txt").read_text().splitlines():
        w = line.split()
        if not w or w[0].startswith("#"):
            continue
        p = [float(x) for x in w[4:]]
        fx, fy, cx, cy = (p[0], p[1], p[2], p[3]) if w[1] == "PINHOLE" else (p[0], p[0], p[1], p[2])
        intrinsics[w[0]] = (np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), int(w[2]), int(w[3]))
    cameras = []
    lines = [line for line in (folder / "images.txt").read_text().splitlines() if not line.startswith("#")]
    for line in lines[::2]:  # each image line is followed by its (possibly empty) 2D points line
        w = line.split()
        if len(w) < 10:
            continue
        qw, qx, qy, qz, tx, ty, tz = map(float, w[1:8])
        K, width, height = intrinsics[w[8]]
        R = _rotations(np.array([[qw, qx, qy, qz]]))[0]
        cameras.append(Camera.from_rt(K, R, np.array([tx, ty, tz]), width, height, " ".join(w[9:])))
    return cameras


@dataclass
class Scene:
    """What the viewer shows of a work directory or a file.

    Attributes:
        source: the work directory or file it was loaded from.
        splats: :func:`splat_arrays` of the Gaussians, or None.
        mesh: the mesh file (``mesh.glb`` before ``mesh.ply``), or None.
        cameras: the training cameras (OpenCV axes), with, per camera, its **photos** file and its
            **maps** folder (``maps/<view>/``), each None where there is none.
    """

    source: Path
    splats: Optional[dict] = None
    mesh: Optional[Path] = None
    cameras: list[Camera] = field(default_factory=list)
    photos: list[Optional[Path]] = field(default_factory=list)
    maps: list[Optional[Path]] = field(default_factory=list)


_MESH_SUFFIXES = (".ply", ".glb", ".gltf", ".obj", ".stl", ".off")


def load_scene(path: Union[str, Path]) -> Scene:
    """A work directory of ``gs2m reconstruct`` (``splats.ply``, ``mesh.glb``/``mesh.ply``,
    ``cameras/``, ``maps/``), a splat ``.ply`` (INRIA layout) or a mesh file, for the viewer.

    Raises:
        InputError: the path does not exist, is not a splat or mesh file, or is a folder with no
            result in it (the message names what is missing and the command that makes it).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path} does not exist; give a work directory of gs2m reconstruct, a splat .ply or a mesh")
    if path.is_file():
        if path.suffix.lower() not in _MESH_SUFFIXES:
            raise InputError(f"{path}: not a splat .ply or a mesh ({', '.join(_MESH_SUFFIXES)})")
        if path.suffix.lower() == ".ply" and is_splat_ply(path):
            return Scene(path, splats=splat_arrays(read_splats(path)))
        return Scene(path, mesh=path)
    scene = Scene(path)
    if (path / "splats.ply").is_file():
        scene.splats = splat_arrays(read_splats(path / "splats.ply"))
    scene.mesh = next((p for p in (path / "mesh.glb", path / "mesh.ply") if p.is_file()), None)
    if scene.splats is None and scene.mesh is None:
        started = " (a run started here but has not finished: re-run it with --resume)" if (
            path / "state.json").is_file() else ""
        raise InputError(f"{path} holds no gs2m result: no splats.ply, mesh.glb or mesh.ply{started}. Make them with: "
                         f"gs2m reconstruct PHOTOS --workdir {path}")
    if (path / "cameras" / "images.txt").is_file():
        scene.cameras = read_cameras(path / "cameras")
        for cam in scene.cameras:
            stem = Path(cam.name).stem
            photo = path / "sfm" / "undistorted" / "images" / cam.name
            maps = path / "maps" / stem
            scene.photos.append(photo if photo.is_file() else None)
            scene.maps.append(maps if maps.is_dir() else None)
    return scene


def _thumbnail(image: np.ndarray) -> np.ndarray:
    """An RGB uint8 image strided down to a long side of at most :data:`THUMBNAIL` pixels."""
    if image.ndim == 2:
        image = image[..., None]
    if image.shape[-1] < 3:  # grey (or grey + alpha)
        image = np.repeat(image[..., :1], 3, axis=-1)
    step = max(1, math.ceil(max(image.shape[:2]) / THUMBNAIL))
    return np.ascontiguousarray(image[::step, ::step, :3])


def _subsample(splats: dict, cap: int) -> dict:
    """At most ``cap`` Gaussians, a fixed random subset (the same one for the same count)."""
    n = len(splats["centers"])
    if n <= cap:
        return splats
    keep = np.sort(np.random.default_rng(0).choice(n, cap, replace=False))
    return {k: v[keep] for k, v in splats.items()}


# --------------------------------------------------------------------------- the server


def parse_address(value: Optional[str], default_port: int = 8080) -> tuple[str, int]:
    """``"8081"``, ``"0.0.0.0:8081"`` or None/``""`` (127.0.0.1:8080) to ``(host, port)``.

    Raises:
        InputError: the port is not a number in 1..65535.
    """
    host, _, port = (value or "").rpartition(":")
    try:
        number = int(port) if port else default_port
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise InputError(f"viewer address {value!r}: expected PORT or HOST:PORT, PORT in 1..65535")
    return host or "127.0.0.1", number


def _check_port(host: str, port: int, flag: str) -> None:
    """InputError naming ``flag`` when ``port`` cannot be bound on ``host``: viser itself would
    silently move to the next free port, and the printed URL would be wrong."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as err:
            raise InputError(f"cannot serve the viewer on {host}:{port}: {err.strerror or err} (is another viewer "
                             f"running?); choose another port with {flag} {port + 1}") from err


def address_lines(host: str, port: int) -> str:
    """The lines that tell the user where the viewer is, with the ``ssh -L`` line for a remote
    machine."""
    shown = socket.gethostname() if host in ("0.0.0.0", "::", "") else host
    return (f"gs2m: viewer at http://{shown}:{port}\n"
            f"      from another machine: ssh -L {port}:127.0.0.1:{port} {socket.gethostname()}, "
            f"then open http://localhost:{port}")


class Viewer:
    """A local web viewer (a viser server) of Gaussians, a mesh and cameras, with toggles.

    Args:
        host: address to bind (default 127.0.0.1: this machine only; 0.0.0.0 for every interface).
        port: TCP port.
        flag: the option that sets the port, named when it is in use.

    Raises:
        MissingDependencyError: viser is not installed (the message says ``pip install 'gs2m[viewer]'``).
        InputError: the port is in use (the message names ``flag`` and a port to try).

    Example:
        >>> viewer = gs2m.viewer.Viewer(port=8080)  # doctest: +SKIP
        >>> viewer.show(gs2m.viewer.load_scene("sample_gs2m"))  # doctest: +SKIP
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, *, flag: str = "--port") -> None:
        viser = _viser()
        _check_port(host, port, flag)
        self._so3 = viser.transforms.SO3
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the caller prints the address
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if self.server.get_port() != port:  # taken between the check and viser's bind
            self.server.stop()
            raise InputError(f"port {port} on {host} was taken as the viewer started; choose another with {flag} {port + 1}")
        self.host, self.port = host, port
        self.cameras: list[Camera] = []
        self._center, self._up = np.zeros(3), np.array([0.0, 0.0, 1.0])  # viser's default up: +z
        self._nodes: dict[str, list] = {"Gaussians": [], "Mesh": [], "Cameras": []}
        gui = self.server.gui
        with gui.add_folder("Show"):
            self._boxes = {name: gui.add_checkbox(name, True) for name in self._nodes}
        for name, box in self._boxes.items():
            box.on_update(lambda _, name=name: self.set_visible(name, self._boxes[name].value))
        self._view = gui.add_folder("Camera")
        self._maps: list[Optional[Path]] = []
        self._view_items: list = []
        with self._view:
            self._view_items.append(gui.add_markdown("Click a camera (or pick one above) to see its maps."))
        self.server.on_client_connect(self._greet)

    # ---- scene content

    def show(self, scene: Scene) -> None:
        """Show everything ``scene`` holds."""
        if scene.cameras:
            self.set_cameras(scene.cameras, scene.photos, scene.maps)
        if scene.mesh is not None:
            self.set_mesh(scene.mesh)
        if scene.splats is not None:
            self.set_splats(scene.splats)

    def set_splats(self, splats: dict) -> None:
        """Show (or replace) the Gaussians: a dict of :func:`splat_arrays`."""
        if not self.cameras and len(splats["centers"]):
            self._center = np.median(splats["centers"], axis=0)
        node = self.server.scene.add_gaussian_splats("/gaussians", **splats, visible=self._visible("Gaussians"))
        self._nodes["Gaussians"] = [node]

    def set_mesh(self, path: Union[str, Path]) -> None:
        """Show a mesh file (a ``.glb`` with its textures, in the cameras' frame when they are shown;
        anything else through trimesh)."""
        path = Path(path)
        if path.suffix.lower() == ".glb":
            # gs2m's GLB is turned so that the capture's up is glTF's +Y (glb.write_glb): with the
            # cameras shown, turn it back into their frame, the Gaussians' and the PLY's.
            wxyz = np.array([1.0, 0.0, 0.0, 0.0])
            if self.cameras:
                from .glb import up_direction, upright_rotation

                turn = upright_rotation(up_direction([c.viewmat for c in self.cameras]))
                wxyz = self._so3.from_matrix(turn.T).wxyz
            node = self.server.scene.add_glb("/mesh", path.read_bytes(), wxyz=wxyz, visible=self._visible("Mesh"))
        else:
            import trimesh

            mesh = trimesh.load(path, process=False, force="mesh")
            node = self.server.scene.add_mesh_trimesh("/mesh", mesh, visible=self._visible("Mesh"))
        self._nodes["Mesh"] = [node]

    def set_cameras(self, cameras: Sequence[Camera], photos: Optional[Sequence[Union[Path, np.ndarray, None]]] = None,
                    maps: Optional[Sequence[Optional[Path]]] = None) -> None:
        """Show the cameras as frusta with their photos (files or uint8 images, when given); a
        click on one shows its maps (the PNG files in its ``maps`` folder)."""
        from .images import read_image

        self.cameras = list(cameras)
        self._maps = list(maps) if maps else [None] * len(cameras)
        centers = np.array([c.center for c in cameras])
        # Turntable or hand-held, the photographer's "up" is on average the cameras' -y axis.
        up = -np.mean([c.c2w[:3, 1] for c in cameras], axis=0)
        if np.linalg.norm(up) > 1e-6:
            self._up = up / np.linalg.norm(up)
            self.server.scene.set_up_direction(self._up)
        self._center = centers.mean(axis=0)
        size = 0.1 * float(np.median(np.linalg.norm(centers - self._center, axis=1)) or 1.0)
        nodes = []
        for i, cam in enumerate(cameras):
            photo = photos[i] if photos else None
            image = None if photo is None else _thumbnail(read_image(photo) if isinstance(photo, Path) else photo)
            node = self.server.scene.add_camera_frustum(
                f"/cameras/{i}", fov=2 * math.atan(cam.height / (2 * cam.K[1, 1])), aspect=cam.width / cam.height,
                scale=size, thickness=size / 40, image=image, wxyz=self._so3.from_matrix(cam.c2w[:3, :3]).wxyz,
                position=cam.center, visible=self._visible("Cameras"))
            node.on_click(lambda _, i=i: self._select(i))
            nodes.append(node)
        self._nodes["Cameras"] = nodes
        names = [c.name for c in cameras]
        with self._view:
            pick = self.server.gui.add_dropdown("Look through", ["-", *names], order=-1)

        @pick.on_update
        def _(event: Any) -> None:
            if event.client is not None and pick.value in names:
                i = names.index(pick.value)
                self.look_through(event.client, self.cameras[i])
                self._select(i)

    # ---- the browser's camera

    def look_through(self, client: Any, camera: Camera) -> None:
        """Set a connected client's view to ``camera``: its pose and vertical field of view."""
        c2w = camera.c2w
        forward = c2w[:3, 2]
        depth = max(float((self._center - camera.center) @ forward), 1e-3)
        with client.atomic():
            client.camera.fov = 2 * math.atan(camera.height / (2 * camera.K[1, 1]))
            client.camera.position = camera.center
            client.camera.wxyz = self._so3.from_matrix(c2w[:3, :3]).wxyz
            # Orbit around the scene's centre, along the camera's axis (the view does not move).
            client.camera.look_at = camera.center + depth * forward

    def _greet(self, client: Any) -> None:
        """A new browser looks at the scene's centre, from above and behind the first camera
        (the object and the frusta around it in view)."""
        if not self.cameras:
            client.camera.look_at = self._center
            return
        away = self.cameras[0].center - self._center
        distance = float(np.linalg.norm(away)) or 1.0
        direction = away / distance + 1.2 * self._up
        with client.atomic():
            client.camera.up_direction = self._up
            client.camera.position = self._center + 1.4 * distance * direction / np.linalg.norm(direction)
            client.camera.look_at = self._center

    def _select(self, i: int) -> None:
        """Show camera ``i``'s name, a button to look through it and its maps in the panel."""
        from .images import read_image

        gui, cam, maps = self.server.gui, self.cameras[i], self._maps[i]
        for item in self._view_items:
            item.remove()
        with self._view:
            self._view_items = [gui.add_markdown(f"**{cam.name}** ({cam.width}×{cam.height})")]
            look = gui.add_button("Look through it")
            look.on_click(lambda event: self.look_through(event.client, cam))
            self._view_items.append(look)
            for name in MAPS:
                if maps is not None and (maps / f"{name}.png").is_file():
                    image = _thumbnail(read_image(maps / f"{name}.png"))
                    self._view_items.append(gui.add_image(image, label=name))

    def set_visible(self, name: str, on: bool) -> None:
        """Show or hide ``"Gaussians"``, ``"Mesh"`` or ``"Cameras"`` (as their checkboxes do)."""
        self._boxes[name].value = on
        for node in self._nodes[name]:
            node.visible = on

    def _visible(self, name: str) -> bool:
        return bool(self._boxes[name].value)

    def close(self) -> None:
        """Stop the server (connected pages stop updating)."""
        with contextlib.redirect_stdout(io.StringIO()):  # viser's "Server stopped"
            self.server.stop()


class LiveView:
    """The viewer of a training run: call :meth:`update` after every step.

    While a browser is connected it reads the Gaussians back from the trainer every ``every``
    iterations (at most :data:`MAX_LIVE_GAUSSIANS`, a fixed random subset above that) and shows the
    iteration, the rate, the ETA and the loss curve (refreshed at most twice a second). With no
    browser connected an update only records the loss. Reading back changes nothing in the run.
    A page that connects later gets the Gaussians and the status at the next step.

    Args:
        viewer: the :class:`Viewer` to draw in.
        total: the run's last iteration.
        every: iterations between Gaussian updates (default: a hundredth of the run, at least 10).
    """

    def __init__(self, viewer: Viewer, total: int, every: Optional[int] = None) -> None:
        self.viewer, self.total = viewer, total
        self.every = every or max(10, total // 100)
        gui = viewer.server.gui
        self._status = gui.add_markdown("**Training**: starting", order=-1)
        self._plot = gui.add_uplot((np.zeros(0), np.zeros(0)), ({"label": "iteration"}, {"label": "loss", "stroke": "#c33"}),
                                   title="loss", aspect=2.0, order=-0.5, scales={"x": {"time": False}})
        self._its: list[int] = []
        self._losses: list[float] = []
        self._pushed: Optional[int] = None  # iteration of the last Gaussians sent
        self._start: Optional[tuple[float, int]] = None
        self._shown = 0.0

    def update(self, trainer: "Trainer", step: dict) -> None:
        """Record ``step`` (a :meth:`gs2m.Trainer.step` dict); refresh what a browser sees."""
        it = int(step["iteration"])
        self._its.append(it)
        self._losses.append(float(step["loss"]))
        now = time.perf_counter()
        if self._start is None:
            self._start = (now, it)
        if not self.viewer.server.get_clients():
            return  # nobody looks: nothing to read or send (a page that connects is served at the next step)
        if self._pushed is None or it - self._pushed >= self.every or it >= self.total:
            self.viewer.set_splats(_subsample(splat_arrays(trainer.gaussians()), MAX_LIVE_GAUSSIANS))
            self._pushed = it
        if now - self._shown >= 0.5 or it >= self.total:
            self._shown = now
            t0, it0 = self._start
            rate = (it - it0) / (now - t0) if now > t0 and it > it0 else 0.0
            eta = f"{(self.total - it) / rate:.0f} s" if rate else "-"
            self._status.content = (f"**Training**: iteration {it} / {self.total} · {rate:.1f} it/s · ETA {eta} · "
                                    f"{int(step['num_gaussians']):,} Gaussians · loss {step['loss']:.4f}")
            k = max(1, len(self._its) // 1000)  # the curve at most ~1000 points
            self._plot.data = (np.array(self._its[::k], np.float64), np.array(self._losses[::k], np.float64))

    def remove(self) -> None:
        """Take the status line and the loss curve out of the panel."""
        self._status.remove()
        self._plot.remove()

    def done(self, trainer: "Trainer", note: str) -> None:
        """Show the trained Gaussians and say the training has finished (``note``: what the run
        does next)."""
        self.viewer.set_splats(_subsample(splat_arrays(trainer.gaussians()), MAX_LIVE_GAUSSIANS))
        self._status.content = f"**Training done** ({trainer.iteration} iterations). {note}"


# --------------------------------------------------------------------------- `gs2m view`


def _view(args: Any) -> int:
    scene = load_scene(args.path)  # InputError before the port is taken
    viewer = Viewer(args.host, args.port)
    viewer.show(scene)
    print(address_lines(args.host, args.port), flush=True)
    print("      Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        viewer.close()


def add_parser(sub: Any) -> None:
    """Register ``gs2m view`` on the CLI's subparsers."""
    p = sub.add_parser(
        "view", help="look at a result in the browser: Gaussians, mesh, cameras with photos and maps (gs2m[viewer])",
        description="A local web viewer (viser) of a work directory of gs2m reconstruct, a Gaussian splat .ply "
        "(INRIA layout) or a mesh: toggles for the Gaussians, the mesh and the cameras; a click on a camera shows "
        "its photo's maps. Needs the viewer extra: pip install 'gs2m[viewer]'.")
    p.add_argument("path", help="a work directory (WORKDIR of gs2m reconstruct), a splat .ply or a mesh file")
    p.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1: this machine only; 0.0.0.0: every interface)")
    p.set_defaults(run=_view)
