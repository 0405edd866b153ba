"""``gs2m batch``: many objects, one Ray task each, resumable per object, one summary.

A catalogue is a folder whose sub-folders are inputs of :func:`gs2m.reconstruct` (photos, a COLMAP
workspace, transforms.json, DTU), or a CSV / TOML file that lists ``name, input`` and per-object
options. Each object runs :func:`gs2m.reconstruct` in a Ray task of its own, into ``OUT/<name>/``
(its work directory: ``mesh.ply``, ``splats.ply``, ``report.json``, checkpoints)::

    OUT/
      summary.md summary.json   a row per object (status, images, Gaussians, time, faces, PSNR, error) and totals
      <name>/batch.json         the object's state: running, finished or failed, with the settings' fingerprint
      <name>/log.jsonl          its events (``--log-json`` of reconstruct)
      <name>/...                its work directory (see :mod:`gs2m.reconstruct`)

A re-run skips finished objects, resumes interrupted ones from their checkpoint and retries failed
ones only when asked (``retry_failed``); an object whose settings changed runs again. Ray is an
optional dependency (``pip install "gs2m[batch]"``), imported only when a batch runs.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import os
import socket
import sys
import typing
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Union

from .cli import _EXIT_HELP, Exit, _exit_code, add_options, options_from_args
from .errors import InputError, MissingDependencyError
from .options import _PER_RUN, ReconstructOptions, read_toml, resolve_options
from .workdir import fingerprint, write_atomic

__all__ = ["batch", "read_catalogue", "Entry", "ObjectResult", "Failure", "add_parser"]

#: Options batch sets for each object itself: not accepted from the caller or the catalogue.
_SET_BY_BATCH = frozenset({"workdir", *_PER_RUN})
#: The file the driver writes into OUT and every task reads back: the shared-filesystem check.
_MARKER = ".gs2m-batch"


@dataclass
class Entry:
    """One object of a catalogue: its name (the folder ``OUT/<name>/``), its input and own options."""

    name: str
    input: Path
    options: dict = dataclasses.field(default_factory=dict)


@dataclass
class ObjectResult:
    """A finished object of :func:`batch`.

    Not a :class:`gs2m.Result`: that one holds the trainer, whose Gaussians live on the GPU of the
    Ray worker that trained them. A batch gives back what is on disk.

    Attributes:
        name: the object's name.
        input: its input folder.
        workdir: ``OUT/<name>``, its work directory (splats, maps, report).
        mesh_path: ``OUT/<name>/mesh.ply``.
        report: the content of its ``report.json``.
        earlier: True when it finished in an earlier run (skipped in this one).
    """

    name: str
    input: str
    workdir: Path
    mesh_path: Path
    report: dict
    earlier: bool = False


@dataclass
class Failure:
    """An object of :func:`batch` that failed (the others went on).

    Attributes:
        name: the object's name.
        input: its input folder.
        workdir: ``OUT/<name>`` (``sfm/colmap.log`` and ``report.json`` when it got that far).
        error: what failed, as ``"ExceptionType: message"``.
        kind: the name of the :class:`gs2m.cli.Exit` code ``gs2m reconstruct`` would have exited
            with (``INPUT``, ``ADAPTER``, ``MEMORY``, ``DEVICE_LOST``, ``INTERNAL``), or ``CRASHED``:
            the worker process died (after Ray's retries) or Ray lost the task.
        report: the content of its ``report.json`` when the run wrote one, else None.
        earlier: True when it failed in an earlier run and was not retried (``retry_failed``).
    """

    name: str
    input: str
    workdir: Path
    error: str
    kind: str
    report: Optional[dict] = None
    earlier: bool = False


# --------------------------------------------------------------------------- the catalogue


def read_catalogue(catalogue: Union[str, Path]) -> list[Entry]:
    """The objects of a catalogue: a folder of input folders, or a ``.csv`` / ``.toml`` list.

    * a folder: each sub-folder (not hidden) is an object named after it, no own options;
    * a CSV file: a header ``name,input[,option,...]``, then an object a line; an option column
      holds the object's value of that :class:`gs2m.ReconstructOptions` field (empty: the batch's);
    * a TOML file: ``[[object]]`` tables with ``name``, ``input`` and options (``train = {...}``
      for TrainConfig fields).

    Relative inputs are relative to the catalogue file's folder. Lines starting with ``#`` in a CSV
    are comments.

    Raises:
        InputError: a missing catalogue, a bad header or value, an unknown option, a name that is
            not a plain folder name or that repeats (the message names the line or table).
    """
    path = Path(catalogue)
    if path.is_dir():
        entries = [Entry(p.name, p) for p in sorted(path.iterdir()) if p.is_dir() and not p.name.startswith(".")]
    elif path.suffix.lower() == ".csv" and path.is_file():
        entries = _read_csv(path)
    elif path.suffix.lower() == ".toml" and path.is_file():
        entries = _read_toml(path)
    elif not path.exists():
        raise InputError(f"catalogue {path} does not exist; give a folder of object folders, or a .csv / .toml list")
    else:
        raise InputError(f"catalogue {path}: give a folder of object folders, or a .csv / .toml file listing "
                         "name, input[, options]")
    if not entries:
        raise InputError(f"catalogue {path} lists no objects; put one input folder per object in it (or a line "
                         "per object in the CSV / an [[object]] table per object in the TOML)")
    seen: dict[str, str] = {}
    for e in entries:
        if not e.name or e.name.startswith(".") or "/" in e.name or "\\" in e.name:
            raise InputError(f"catalogue {path}: object name {e.name!r} must be a plain folder name (it names "
                             "OUT/<name>/): no slashes, not empty, not starting with '.'")
        if e.name.lower() in seen:  # case-insensitive filesystems would merge the two folders
            raise InputError(f"catalogue {path}: object names {seen[e.name.lower()]!r} and {e.name!r} clash; "
                             "give each object its own name")
        seen[e.name.lower()] = e.name
        e.input = e.input.absolute()  # tasks may run in another folder, or on another node
    return entries


def _read_csv(path: Path) -> list[Entry]:
    entries = []
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header: Optional[list[str]] = None
        for row in rows:
            if not any(cell.strip() for cell in row) or row[0].lstrip().startswith("#"):
                continue
            where = f"catalogue {path}, line {rows.line_num}"
            if header is None:
                header = [cell.strip().replace("-", "_") for cell in row]
                if header[:2] != ["name", "input"]:
                    raise InputError(f"{where}: the header must start with name,input (then option columns), "
                                     f"got {','.join(row)}")
                _check_options(where, header[2:])
                continue
            if len(row) > len(header):
                raise InputError(f"{where}: {len(row)} cells, the header has {len(header)}; quote cells that hold commas")
            cells = dict(zip(header, (cell.strip() for cell in row)))
            if not cells.get("name") or not cells.get("input"):
                raise InputError(f"{where}: every object needs a name and an input, got {','.join(row)}")
            options = {k: _cell(where, k, v) for k, v in cells.items() if k not in ("name", "input") and v}
            entries.append(Entry(cells["name"], path.parent / cells["input"], options))
    return entries


def _read_toml(path: Path) -> list[Entry]:
    data = read_toml(path, "catalogue")
    tables = data.get("object")
    if set(data) != {"object"} or not isinstance(tables, list):
        raise InputError(f"catalogue {path}: expected [[object]] tables (name = ..., input = ..., options), "
                         f"got the keys {', '.join(sorted(data)) or 'none'}")
    entries = []
    for i, table in enumerate(tables, 1):
        where = f"catalogue {path}, [[object]] number {i}"
        options = {k.replace("-", "_"): v for k, v in table.items() if k not in ("name", "input")}
        if not isinstance(table.get("name"), str) or not isinstance(table.get("input"), str):
            raise InputError(f"{where}: needs name = \"...\" and input = \"...\" (strings)")
        _check_options(where, list(options))
        entries.append(Entry(table["name"], path.parent / table["input"], options))
    return entries


def _check_options(where: str, keys: list[str]) -> None:
    known = {f.name for f in dataclasses.fields(ReconstructOptions)} - _SET_BY_BATCH
    for key in keys:
        if key not in known:
            why = "gs2m batch sets it for each object" if key in _SET_BY_BATCH else "not a reconstruct option"
            raise InputError(f"{where}: option {key!r}: {why}; the options are {', '.join(sorted(known))}")


def _cell(where: str, key: str, text: str) -> Any:
    """A CSV cell as the type of its ReconstructOptions field."""
    if key == "train":
        raise InputError(f"{where}: TrainConfig overrides (train) go in a TOML catalogue or --config, not a CSV")
    hint = typing.get_type_hints(ReconstructOptions)[key]
    kind = next((t for t in (bool, int, float) if t is hint or t in typing.get_args(hint)), str)
    if kind is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
    else:
        try:
            return kind(text)
        except ValueError:
            pass
    raise InputError(f"{where}: {key} = {text!r} is not {'an' if kind is int else 'a'} {kind.__name__}")


# --------------------------------------------------------------------------- one object (a Ray task)


def _run_object(name: str, input: str, out: str, options: dict, key: str, token: str) -> Union[ObjectResult, Failure]:
    """Reconstruct one object into ``out/name``, in a Ray worker process of its own.

    The worker serves this one task (``max_calls=1``): lavapipe and rayon read their thread caps
    (``LP_NUM_THREADS``, ``RAYON_NUM_THREADS``) once per process, from the task's environment.
    Every error comes back as a :class:`Failure` (Ray does not retry it: it would fail again);
    only a dying worker is retried by Ray. Ctrl-C (``ray.cancel``) checkpoints and stops.
    """
    import ray

    from .reconstruct import reconstruct

    workdir = Path(out) / name
    ran = {"node": socket.gethostname(), "pid": os.getpid(), "threads": os.environ.get("LP_NUM_THREADS"), "adapter": None}
    try:
        marker = Path(out) / _MARKER
        if not (marker.is_file() and marker.read_text() == token):
            raise InputError(f"--out {out} on node {ran['node']} is not the folder the driver writes to: on a "
                             "multi-node Ray cluster put the catalogue and --out on a shared filesystem, mounted at "
                             "the same path on every node")
        if not Path(input).exists():
            raise InputError(f"input {input} does not exist on node {ran['node']}; check the catalogue (on a "
                             "multi-node cluster it must be on a shared filesystem, at the same path on every node)")
        prev = _read_json(workdir / "batch.json")
        # Interrupted (the driver or the worker died) or retried: continue from the checkpoint,
        # which train_stage takes only when it was made with the same settings.
        resume = prev.get("key") == key and prev.get("status") in ("running", "failed")
        gpus = ray.get_gpu_ids()
        # Ray hands out GPUs through CUDA_VISIBLE_DEVICES, which Vulkan ignores: name the GPU instead.
        ran["adapter"] = options.get("adapter") or (f"gpu:{gpus[0]}" if gpus else None)
        workdir.mkdir(parents=True, exist_ok=True)
        _write_state(workdir, key, "running", name=name, input=input, **ran)
        result = reconstruct(input, None, **{**options, "adapter": ran["adapter"]}, workdir=str(workdir),
                             resume=resume, quiet=True, log_json=str(workdir / "log.jsonl"))
        item: Union[ObjectResult, Failure] = ObjectResult(name, input, workdir, result.mesh_path, result.report)
    except Exception as err:  # noqa: BLE001 — every failure stays this object's
        code, _ = _exit_code(err)
        report = _read_json(workdir / "report.json")
        item = Failure(name, input, workdir, f"{type(err).__name__}: {err}", code.name,
                       report if report.get("status") == "failed" else None)
    _write_outcome(item, key, **ran)
    return item


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _write_state(workdir: Path, key: str, status: str, **fields: Any) -> None:
    """``OUT/<name>/batch.json``: what a re-run needs to skip, resume or retry the object, and where it ran."""
    if workdir.is_dir():
        write_atomic(workdir / "batch.json", json.dumps({"key": key, "status": status, **fields}, indent=2))


def _write_outcome(item: Union[ObjectResult, Failure], key: str, **fields: Any) -> None:
    failure = {"error": item.error, "kind": item.kind} if isinstance(item, Failure) else {}
    _write_state(item.workdir, key, "failed" if failure else "finished", name=item.name, input=item.input, **fields,
                 **failure)


def _earlier(e: Entry, workdir: Path, key: str, retry_failed: bool) -> Union[ObjectResult, Failure, None]:
    """The object's outcome from an earlier run with the same settings, when this run skips it."""
    state = _read_json(workdir / "batch.json")
    if state.get("key") != key:
        return None
    report = _read_json(workdir / "report.json")
    if state.get("status") == "finished" and report.get("status") == "finished" and (workdir / "mesh.ply").is_file():
        return ObjectResult(e.name, str(e.input), workdir, workdir / "mesh.ply", report, earlier=True)
    if state.get("status") == "failed" and not retry_failed:
        return Failure(e.name, str(e.input), workdir, state.get("error", "?"), state.get("kind", "?"),
                       report if report.get("status") == "failed" else None, earlier=True)
    return None


# --------------------------------------------------------------------------- the driver


def batch(catalogue: Union[str, Path], out: Union[str, Path], *, address: Optional[str] = None,
          gpus_per_object: Optional[float] = None, cpus_per_object: float = 1, retry_failed: bool = False,
          max_retries: int = 2, quiet: bool = False, **options: Any) -> list[Union[ObjectResult, Failure]]:
    """Reconstruct every object of a catalogue, one Ray task each, into ``out/<name>/``.

    Each task runs :func:`gs2m.reconstruct` (the code path of ``gs2m reconstruct``) with the
    batch's options, overridden by the object's own from the catalogue. A re-run skips finished
    objects, resumes interrupted ones from their checkpoint, and retries failed ones only with
    ``retry_failed``. ``out/summary.md`` and ``out/summary.json`` are rewritten as objects finish.

    On a multi-node cluster the catalogue and ``out`` must be on a shared filesystem, at the same
    path on every node (each task checks it sees the driver's ``out``), and every node needs the
    same gs2m installed.

    Args:
        catalogue: a folder of input folders, or a CSV / TOML list (see :func:`read_catalogue`).
        out: the output folder.
        address: the Ray cluster to join (``ray.init(address=...)``); default ``$RAY_ADDRESS``, a
            cluster ``ray start`` began on this machine, else a new local Ray instance. When Ray
            is already initialised in this process, that instance is used.
        gpus_per_object: GPUs Ray reserves for each object (0: CPUs only); default 1 when the
            cluster has GPUs, else 0. Each task computes on its first GPU (``adapter="gpu:N"``),
            unless ``adapter`` is given.
        cpus_per_object: CPUs Ray reserves for each object; also the task's thread cap (lavapipe,
            rayon, OpenMP; ``sfm_threads=0`` becomes this many threads).
        retry_failed: run the objects that failed in an earlier run again.
        max_retries: Ray's retries of a task whose worker process died (errors are not retried).
        quiet: no progress bar over the objects and no closing lines.
        **options: :class:`gs2m.ReconstructOptions` fields for every object (``preset="fast"``, ...),
            except those batch sets itself: ``workdir`` and the per-run ones (``resume``, ``quiet``,
            ``verbose``, ``log_json``, ...).

    Returns:
        One :class:`ObjectResult` or :class:`Failure` per object, in the catalogue's order.

    Raises:
        InputError: a bad catalogue or option, or resources no node of the cluster has (nothing runs).
        MissingDependencyError: Ray is not installed (``pip install "gs2m[batch]"``).
        KeyboardInterrupt: after the running objects wrote a checkpoint (re-run to continue).
    """
    entries = read_catalogue(catalogue)
    out = Path(out).absolute()  # tasks may run elsewhere: every path they get is absolute
    bad = sorted(set(options) & _SET_BY_BATCH)
    if bad:
        raise InputError(f"batch: option {bad[0]!r} is set by gs2m batch for each object; leave it out")
    if cpus_per_object <= 0 or (gpus_per_object is not None and gpus_per_object < 0):
        raise InputError(f"--cpus-per-object must be > 0 and --gpus-per-object >= 0, got {cpus_per_object} and "
                         f"{gpus_per_object}")
    if Path(catalogue).is_dir() and out.resolve().is_relative_to(Path(catalogue).resolve()):
        raise InputError(f"--out {out} is inside the catalogue folder {catalogue}, whose sub-folders are the objects; "
                         "choose a folder outside it")
    threads = max(1, int(cpus_per_object))
    results: dict[str, Union[ObjectResult, Failure]] = {}
    todo = []
    for e in entries:
        opts, key = _object_options(e, options, threads)  # every option is checked before anything runs
        earlier = _earlier(e, out / e.name, key, retry_failed)
        if earlier is not None:
            results[e.name] = earlier
        else:
            todo.append((e, opts, key))
    out.mkdir(parents=True, exist_ok=True)
    if todo:
        _run_tasks(todo, results, entries, out, address, gpus_per_object, cpus_per_object, threads, max_retries, quiet)
    else:
        write_summary(out, entries, results)
    items = [results[e.name] for e in entries]
    if not quiet:
        failed = [i for i in items if isinstance(i, Failure)]
        print(f"gs2m batch: {len(items) - len(failed)} of {len(items)} objects finished"
              f"{f', {len(failed)} failed' if failed else ''}; summary: {out / 'summary.md'}", flush=True)
        for f in failed:
            print(f"  {f.name}: {f.error}", flush=True)
    return items


def _run_tasks(todo: list, results: dict, entries: list[Entry], out: Path, address: Optional[str],
               gpus_per_object: Optional[float], cpus_per_object: float, threads: int, max_retries: int,
               quiet: bool) -> None:
    """Start (or join) Ray, submit a task per object of ``todo``, collect them into ``results``."""
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        gpus = _check_resources(ray, cpus_per_object, gpus_per_object)
        token = uuid.uuid4().hex
        write_atomic(out / _MARKER, token)
        env = {name: str(threads) for name in ("LP_NUM_THREADS", "RAYON_NUM_THREADS", "OMP_NUM_THREADS")}
        task = ray.remote(max_calls=1, max_retries=max_retries)(_run_object).options(
            num_cpus=cpus_per_object, num_gpus=gpus, runtime_env={"env_vars": env})
        pending = {task.remote(e.name, str(e.input), str(out), opts, key, token): (e, key)
                   for e, opts, key in todo}
        _collect(ray, pending, results, entries, out, quiet)
    finally:
        if started:
            ray.shutdown()


def _object_options(e: Entry, options: dict, threads: int) -> tuple[dict, str]:
    """The object's options (the batch's, then its own) and their fingerprint; InputError names the object."""
    merged = {**options, **e.options}
    if merged.get("sfm_threads") == 0:  # "every core" is the task's share of them
        merged["sfm_threads"] = threads
    try:
        resolve_options(merged)
    except InputError as err:
        raise InputError(f"object {e.name}: {err}") from None
    return merged, fingerprint({"input": str(e.input.resolve()), "options": merged})


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise MissingDependencyError("gs2m batch runs on Ray, which is not installed: pip install 'gs2m[batch]'") from err
    return ray


def _check_resources(ray: Any, cpus: float, gpus: Optional[float]) -> float:
    """The GPUs per object (default: 1 when the cluster has GPUs); InputError when no node has
    what one object asks for, where Ray would wait forever."""
    nodes = [n["Resources"] for n in ray.nodes() if n["Alive"]]
    if gpus is None:
        gpus = 1 if any(n.get("GPU", 0) > 0 for n in nodes) else 0
    if not any(n.get("CPU", 0) >= cpus and n.get("GPU", 0) >= gpus for n in nodes):
        have = "; ".join(f"{n.get('CPU', 0):g} CPUs, {n.get('GPU', 0):g} GPUs" for n in nodes)
        raise InputError(f"no node of the Ray cluster has {cpus:g} CPUs and {gpus:g} GPUs for one object (nodes: "
                         f"{have}); lower --cpus-per-object / --gpus-per-object")
    return gpus


def _collect(ray: Any, pending: dict, results: dict, entries: list[Entry], out: Path, quiet: bool) -> None:
    """Wait for the tasks, a progress bar over the objects, the summary rewritten as each ends."""
    from tqdm import tqdm  # type: ignore[import-untyped, unused-ignore]

    bar = tqdm(total=len(entries), initial=len(results), desc="objects", unit="object", disable=quiet,
               dynamic_ncols=True, file=sys.stderr)
    try:
        write_summary(out, entries, results)
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            e, key = pending.pop(ref)
            try:
                results[e.name] = ray.get(ref)
            except ray.exceptions.RayError as err:  # the worker died after Ray's retries, or the task was lost
                results[e.name] = Failure(e.name, str(e.input), out / e.name, f"{type(err).__name__}: {err}", "CRASHED")
                _write_outcome(results[e.name], key)
            bar.update(1)
            bar.set_postfix(failed=sum(isinstance(r, Failure) for r in results.values()), refresh=False)
            write_summary(out, entries, results)
    except KeyboardInterrupt:
        for ref in pending:  # a KeyboardInterrupt in each task: training writes its checkpoint, then stops
            ray.cancel(ref)
        ray.wait(list(pending), num_returns=len(pending), timeout=60)
        raise
    finally:
        bar.close()


# --------------------------------------------------------------------------- the summary


def _row(item: Union[ObjectResult, Failure]) -> dict:
    r = item.report or {}
    train, mesh, inputs = r.get("training") or {}, r.get("mesh") or {}, r.get("inputs") or {}
    failed = isinstance(item, Failure)
    return {
        "name": item.name,
        "status": ("failed" if failed else "finished") + (" earlier" if item.earlier else ""),
        "input": item.input,
        "registered": len(inputs["registered"]) if "registered" in inputs else None,
        "images": inputs.get("num_images"),
        "gaussians": train.get("num_gaussians"),
        "seconds": r.get("total_seconds"),
        "faces": mesh.get("faces"),
        "psnr": train.get("psnr_train"),
        "error": item.error if isinstance(item, Failure) else None,
        "kind": item.kind if isinstance(item, Failure) else None,
        "report": f"{item.name}/report.md" if (item.workdir / "report.md").is_file() else None,
    }


def write_summary(out: Path, entries: list[Entry], results: dict) -> None:
    """``out/summary.json`` and ``out/summary.md``: a row per object that has ended, then the totals."""
    rows = [_row(results[e.name]) for e in entries if e.name in results]
    done = [r for r in rows if r["status"].startswith("finished")]
    totals = {
        "objects": len(entries), "finished": len(done), "failed": len(rows) - len(done),
        "pending": len(entries) - len(rows), "skipped": sum(r["status"].endswith("earlier") for r in rows),
        "seconds": round(sum(r["seconds"] or 0 for r in rows), 2), "faces": sum(r["faces"] or 0 for r in done),
        "gaussians": sum(r["gaussians"] or 0 for r in done),
    }
    write_atomic(out / "summary.json", json.dumps({"objects": rows, "totals": totals}, indent=2))

    def cell(value: Any, fmt: str = "{}") -> str:
        return "" if value is None else fmt.format(value).replace("|", "\\|").replace("\n", " ")

    lines = [f"# gs2m batch: {len(entries)} objects", "",
             f"{totals['finished']} finished, {totals['failed']} failed, {totals['pending']} pending "
             f"({totals['skipped']} from earlier runs); {totals['faces']:,} faces and {totals['gaussians']:,} Gaussians "
             f"in all; {totals['seconds']:.1f} s of object time.", "",
             "| object | status | images | Gaussians | time | faces | PSNR | error |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = f"[{r['name']}]({r['report']})" if r["report"] else r["name"]
        images = f"{r['registered']}/{r['images']}" if r["images"] is not None else None
        lines.append(f"| {cell(name)} | {r['status']} | {cell(images)} | {cell(r['gaussians'], '{:,}')} | "
                     f"{cell(r['seconds'], '{:.1f} s')} | {cell(r['faces'], '{:,}')} | {cell(r['psnr'], '{:.2f} dB')} | "
                     f"{cell(r['error'])} |")
    write_atomic(out / "summary.md", "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- the command


def _command(args: argparse.Namespace) -> int:
    try:
        items = batch(args.catalogue, args.out, address=args.address, gpus_per_object=args.gpus_per_object,
                      cpus_per_object=args.cpus_per_object, retry_failed=args.retry_failed, quiet=args.quiet,
                      **options_from_args(args))
    except KeyboardInterrupt:
        print("gs2m: interrupted; every object keeps its last checkpoint: re-run the same gs2m batch command to "
              "continue", file=sys.stderr)
        return Exit.INTERRUPTED
    return Exit.SOME_FAILED if any(isinstance(i, Failure) for i in items) else Exit.DONE


def add_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Register ``gs2m batch`` (the reconstruction flags are those of ``gs2m reconstruct``)."""
    p = sub.add_parser(
        "batch", help="many objects: one Ray task each (a laptop or a cluster), resumable, one summary",
        description="Reconstruct every object of a catalogue, each in a Ray task running gs2m reconstruct into "
        "OUT/<name>/; OUT/summary.md and summary.json list them. A re-run skips finished objects, resumes "
        "interrupted ones from their checkpoint and retries failed ones with --retry-failed. Each task computes "
        "on the GPU Ray gives it (--adapter gpu:N) with its --cpus-per-object as thread cap. On a multi-node "
        "cluster the catalogue and --out must be on a shared filesystem, at the same path on every node, and "
        "every node needs the same gs2m. Needs Ray: pip install 'gs2m[batch]'. " + _EXIT_HELP,
    )
    p.add_argument("catalogue", help="a folder whose sub-folders are inputs of gs2m reconstruct, or a .csv / .toml "
                   "listing name, input[, options] (CSV: header name,input,<option>...; TOML: [[object]] tables)")
    p.add_argument("--out", required=True, help="output folder: OUT/<name>/ per object, OUT/summary.md")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join (ray.init(address=...); default: $RAY_ADDRESS, a `ray start` cluster "
                        "on this machine, else a new local Ray instance)")
    p.add_argument("--gpus-per-object", type=float, default=None,
                   help="GPUs per object (default: 1 when the cluster has GPUs, else 0: CPUs only)")
    p.add_argument("--cpus-per-object", type=float, default=1,
                   help="CPUs per object, also its thread cap (default 1)")
    p.add_argument("--retry-failed", action="store_true", help="run again the objects that failed in an earlier run")
    add_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar over the objects, no closing lines")
    p.set_defaults(run=_command)
