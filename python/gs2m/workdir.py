"""The work directory: output paths, atomic writes, and ``state.json`` (which stages finished).

Each stage's settings are hashed into a fingerprint; a re-run with the same fingerprint skips the
stage. Every file a re-run reads is written atomically (a temporary file, then ``os.replace``), so
an interrupted run never leaves a half-written one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Optional, Union

from .errors import InputError


def fingerprint(data: Any) -> str:
    """A short stable hash of JSON-able settings (keys sorted; other values by ``str``)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def write_atomic(path: Path, data: Union[str, bytes]) -> None:
    """Write text or bytes to ``path`` through ``.<name>.tmp`` beside it, then rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    if isinstance(data, bytes):
        tmp.write_bytes(data)
    else:
        tmp.write_text(data)
    os.replace(tmp, path)


def copy_atomic(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` through ``.<name>.tmp`` beside it, then rename."""
    tmp = dst.with_name(f".{dst.name}.tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def read_state(workdir: Path) -> dict:
    """``workdir/state.json``, or ``{}`` when it is missing or unreadable (everything re-runs)."""
    try:
        return json.loads((workdir / "state.json").read_text())
    except (OSError, ValueError):
        return {}


def write_state(workdir: Path, state: dict) -> None:
    """Write ``workdir/state.json`` atomically."""
    write_atomic(workdir / "state.json", json.dumps(state, indent=2, default=str))


def output_paths(input_path: Path, out: Optional[Union[str, Path]], workdir: Optional[str]) -> tuple[Optional[Path], Path]:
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
