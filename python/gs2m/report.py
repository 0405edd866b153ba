"""The run report of ``gs2m reconstruct``: ``report.md`` + ``report.json`` and their pictures.

Nothing here needs a GPU or an imaging library: :func:`write_png` is a small PNG encoder (zlib +
struct), :func:`line_chart` draws the loss curve into a numpy raster and :func:`image_grid` tiles
per-view maps into a preview sheet.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from .workdir import write_atomic

__all__ = ["write_png", "to_uint8", "depth_to_uint8", "normal_to_uint8", "line_chart", "image_grid",
           "write_report", "render_markdown"]

_COLOR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}


def write_png(path: Union[str, Path], image: np.ndarray) -> None:
    """Write an 8-bit grey, grey+alpha, RGB or RGBA image as a PNG file (atomically).

    Args:
        path: the file to write.
        image: (H, W) or (H, W, C) uint8 array, C in {1, 2, 3, 4}.

    Raises:
        ValueError: the array is not uint8 or has an unsupported shape.
    """
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] not in _COLOR_TYPES or 0 in arr.shape:
        raise ValueError(f"write_png: expected a non-empty (H, W[, C]) uint8 array, got {arr.dtype} {arr.shape}")
    h, w, c = arr.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), np.ascontiguousarray(arr).reshape(h, w * c)], axis=1)

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF)

    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, _COLOR_TYPES[c], 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))
    write_atomic(Path(path), data)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float image in [0, 1] (NaN → 0) to uint8."""
    return (np.clip(np.nan_to_num(np.asarray(image, np.float32)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def depth_to_uint8(depth: np.ndarray, valid: Optional[np.ndarray] = None) -> tuple[np.ndarray, float, float]:
    """Grey depth picture: near is bright, far is dark, no depth is black.

    Returns:
        ``(image, near, far)``: the (H, W) uint8 picture and the depths mapped to 255 and 1
        (the 2nd and 98th percentiles of the valid depth).
    """
    d = np.asarray(depth, np.float32)
    ok = np.isfinite(d) & (d > 0)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    if not ok.any():
        return np.zeros(d.shape, np.uint8), 0.0, 0.0
    near, far = (float(v) for v in np.percentile(d[ok], [2, 98]))
    far = max(far, near + 1e-6)
    t = np.clip((far - d) / (far - near), 0.0, 1.0)
    img = np.where(ok, 1 + t * 254, 0).astype(np.uint8)
    return img, near, far


def normal_to_uint8(normal: np.ndarray, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Camera-space normals (normalised here) to RGB as (n + 1) / 2; no normal is black."""
    n = np.nan_to_num(np.asarray(normal, np.float32))
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = length[..., 0] > 1e-6
    if valid is not None:
        ok &= np.asarray(valid, bool)
    rgb = (n / np.maximum(length, 1e-6) + 1.0) * 0.5
    return np.where(ok[..., None], to_uint8(rgb), 0).astype(np.uint8)


def line_chart(x: Sequence[float], ys: Sequence[Sequence[float]], *, width: int = 640, height: int = 320,
               log_y: bool = True, colors: Sequence[tuple[int, int, int]] = ((31, 119, 180), (214, 39, 40))) -> np.ndarray:
    """A plain line chart (white background, grey frame and grid, one polyline per series).

    The axes carry no text (there is no font here); ``report.md`` states the ranges under it.

    Args:
        x: the x values (e.g. iterations), increasing.
        ys: one or more series of the same length as ``x``; each is scaled to its own range.
        log_y: plot log10 of positive series.

    Returns:
        (height, width, 3) uint8 image.
    """
    img = np.full((height, width, 3), 255, np.uint8)
    m = 12
    x0, x1, y0, y1 = m, width - m - 1, m, height - m - 1
    for k in range(5):
        gy = y0 + round(k * (y1 - y0) / 4)
        img[gy, x0:x1 + 1] = 225
        gx = x0 + round(k * (x1 - x0) / 4)
        img[y0:y1 + 1, gx] = 225
    img[y0, x0:x1 + 1] = img[y1, x0:x1 + 1] = 120
    img[y0:y1 + 1, x0] = img[y0:y1 + 1, x1] = 120
    xs = np.asarray(x, np.float64)
    if len(xs) < 2:
        return img
    px = x0 + (xs - xs.min()) / max(xs.max() - xs.min(), 1e-12) * (x1 - x0)
    for series, color in zip(ys, colors):
        v = np.asarray(series, np.float64)
        if log_y and np.all(v > 0):
            v = np.log10(v)
        finite = np.isfinite(v)
        if finite.sum() < 2:
            continue
        lo, hi = v[finite].min(), v[finite].max()
        py = y1 - (np.where(finite, v, lo) - lo) / max(hi - lo, 1e-12) * (y1 - y0)
        for i in range(len(px) - 1):
            n = int(max(abs(px[i + 1] - px[i]), abs(py[i + 1] - py[i]))) + 1
            cx = np.linspace(px[i], px[i + 1], n + 1).round().astype(int)
            cy = np.linspace(py[i], py[i + 1], n + 1).round().astype(int)
            for dx, dy in ((0, 0), (0, 1), (1, 0)):  # 2 px thick
                img[np.clip(cy + dy, 0, height - 1), np.clip(cx + dx, 0, width - 1)] = color
    return img


def image_grid(rows: Sequence[Sequence[np.ndarray]], pad: int = 2) -> np.ndarray:
    """Tile equally sized uint8 pictures (grey or RGB) into rows × columns with a white gap."""
    cells = [[np.repeat(c[:, :, None], 3, 2) if c.ndim == 2 else c[:, :, :3] for c in row] for row in rows]
    h = max(c.shape[0] for row in cells for c in row)
    w = max(c.shape[1] for row in cells for c in row)
    ncol = max(len(row) for row in cells)
    out = np.full((len(cells) * (h + pad) + pad, ncol * (w + pad) + pad, 3), 255, np.uint8)
    for r, row in enumerate(cells):
        for c, cell in enumerate(row):
            y, x = pad + r * (h + pad), pad + c * (w + pad)
            out[y:y + cell.shape[0], x:x + cell.shape[1]] = cell
    return out


def _fmt_seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 90 else f"{int(s // 60)} min {s % 60:.0f} s"


def render_markdown(report: dict) -> str:
    """The text of ``report.md`` from the ``report.json`` dictionary."""
    r = report
    lines = [f"# gs2m reconstruction report — {r.get('status', '?')}", ""]
    mesh = r.get("mesh") or {}
    train = r.get("training") or {}
    inputs = r.get("inputs") or {}
    summary = []
    if mesh:
        summary.append(f"mesh **{mesh.get('vertices', 0):,} vertices / {mesh.get('faces', 0):,} faces**, "
                       f"{'watertight' if mesh.get('watertight') else 'not watertight'}")
    if train:
        summary.append(f"**{train.get('num_gaussians', 0):,} Gaussians** after {train.get('iterations', 0)} iterations")
        if train.get("psnr_train") is not None:
            summary.append(f"training-view PSNR **{train['psnr_train']:.2f} dB**")
    if r.get("evaluation"):
        e = r["evaluation"]
        summary.append(f"held-out PSNR **{e['psnr']:.2f} dB**, SSIM **{e['ssim']:.3f}** ({e['num_views']} {e['split']} views)")
    summary.append(f"total **{_fmt_seconds(r.get('total_seconds', 0.0))}** on {r.get('adapter', {}).get('name', '?')}")
    lines += ["; ".join(summary) + ".", ""]
    if r.get("notices"):
        lines += ["## Notices", ""] + [f"- {n}" for n in r["notices"]] + [""]
    lines += ["## Inputs", "",
              f"- input: `{inputs.get('path')}` (detected as **{inputs.get('format')}**)",
              f"- images: {inputs.get('num_images')} given, **{len(inputs.get('registered', []))} used**"
              + (f" ({inputs['registered_percent']:.0f} % registered by structure from motion)" if inputs.get("registered_percent") is not None else ""),
              f"- rejected / not registered: {', '.join(inputs.get('rejected', [])) or 'none'}",
              f"- working resolution: {inputs.get('width')}×{inputs.get('height')} (downscale ×{inputs.get('downscale', 1)})",
              f"- masks: {inputs.get('masks') or 'none'}",
              f"- sparse points: {inputs.get('num_points', 0)}",
              ""]
    a = r.get("adapter") or {}
    lines += ["## Machine", "",
              f"- adapter: {a.get('name')} [{a.get('backend')}, {a.get('device_type')}], driver: {a.get('driver') or '-'}",
              f"- peak host memory (max RSS): {r.get('memory', {}).get('peak_rss_mib') or 0:.0f} MiB; "
              f"estimated GPU memory of the scene: {r.get('memory', {}).get('estimated_gpu_mib', 0):.0f} MiB",
              f"- CPU load at start (1/5/15 min): {r.get('load_average', '-')}",
              ""]
    lines += ["## Stages", "", "| stage | time | notes |", "|---|---:|---|"]
    for s in r.get("stages", []):
        lines.append(f"| {s['name']} | {_fmt_seconds(s['seconds'])} | {s.get('note', '')} |")
    lines += [f"| **total** | **{_fmt_seconds(r.get('total_seconds', 0.0))}** | |", ""]
    if train:
        lines += ["## Training", "",
                  f"- iterations: {train.get('iterations')} ({train.get('iterations_per_second', 0):.2f} it/s), "
                  f"seed {train.get('seed')}, preset `{r.get('config', {}).get('preset')}`",
                  f"- loss: {train.get('loss_first', 0):.4f} → {train.get('loss_last', 0):.4f}; "
                  f"Gaussians: {train.get('gaussians_first', 0):,} → {train.get('num_gaussians', 0):,}",
                  f"- materials: {train.get('materials', 'off')}", ""]
        if train.get("loss_plot"):
            lines += [f"![loss curve]({train['loss_plot']})", "",
                      f"*Loss (blue, log scale, {train.get('loss_min', 0):.4f}–{train.get('loss_max', 0):.4f}) and "
                      f"number of Gaussians (red, {train.get('gaussians_min', 0):,}–{train.get('gaussians_max', 0):,}) "
                      f"over iterations {train.get('curve_from', 0)}–{train.get('iterations', 0)}.*", ""]
    if r.get("preview"):
        lines += ["## Preview", "", f"![preview]({r['preview']})", "",
                  "*Per row, one training view: photo | render | depth (near bright) | normal (camera space). "
                  "All views are in `maps/`.*", ""]
    if mesh:
        lines += ["## Mesh", "",
                  f"- file: `{mesh.get('path')}` (PLY, vertex colours and normals; SfM/dataset frame)",
                  f"- {mesh.get('vertices', 0):,} vertices, {mesh.get('faces', 0):,} faces, "
                  f"{mesh.get('components', '?')} component(s) kept, watertight: {mesh.get('watertight')}, "
                  f"boundary edges: {mesh.get('boundary_edges', '?')}",
                  f"- bounding box: {mesh.get('bounds')}",
                  f"- fusion: voxel {mesh.get('voxel_size')}, truncation {mesh.get('truncation')}, "
                  f"depth cut-off {mesh.get('depth_max')}, free space: {mesh.get('free_space')}, depth: "
                  + (f"first surface at opacity {mesh['surface_opacity']}" if mesh.get("surface_opacity")
                     else "the blend's unbiased depth"), ""]
        glb = mesh.get("glb")
        if glb:
            error = glb.get("vertex_color_error")
            lines[-1:-1] = [f"- GLB: {glb['faces']:,} faces, {glb['texture_size']}² textures ({', '.join(glb['channels'])}) "
                            f"baked from {glb['views']} views, {100 * glb['texels_covered']:.1f} % of the texels seen"
                            + ("" if error is None else f", mean |texture − vertex colour| {error:.3f}")]
    lines += ["## Outputs", ""] + [f"- `{k}`: {v}" for k, v in (r.get("outputs") or {}).items()] + [""]
    if r.get("error"):
        lines += ["## Error", "", r["error"], ""]
    lines += ["## Configuration", "", "Saved as `config.toml` (re-run with `--config config.toml`).", ""]
    return "\n".join(lines)


def write_report(workdir: Union[str, Path], report: dict) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.md`` into ``workdir`` (atomically); return their paths."""
    workdir = Path(workdir)
    paths = (workdir / "report.json", workdir / "report.md")
    for path, text in zip(paths, (json.dumps(report, indent=2, default=_json_default), render_markdown(report))):
        write_atomic(path, text)
    return paths


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)
