"""What one run tells its user: notices, stage timings, progress bars and the JSON event log."""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from contextlib import ExitStack, contextmanager, suppress
from pathlib import Path
from typing import Any, Iterator, Optional, TextIO

from .errors import InputError

logger = logging.getLogger("gs2m")


class Run:
    """Notices, stage timings, progress bars and the JSON event log of one run.

    Args:
        quiet: no progress bars and no notices on stderr (they are still logged and recorded).
        log_json: write one JSON object a line to this file (``-``: stdout).
    """

    def __init__(self, quiet: bool = False, log_json: Optional[str] = None) -> None:
        self.quiet = quiet
        self.notices: list[str] = []
        self.stages: list[dict] = []
        self.start = time.perf_counter()
        self._json = None
        if log_json == "-":
            self._json = sys.stdout
        elif log_json:
            try:
                self._json = open(log_json, "w", buffering=1)
            except OSError as err:
                raise InputError(f"--log-json {log_json}: {err.strerror}; give a file in an existing, writable folder "
                                 "(or - for standard output)") from err

    def event(self, event_name: str, **data: Any) -> None:
        if self._json is not None:
            self._json.write(json.dumps({"event": event_name, "time": round(time.perf_counter() - self.start, 3), **data},
                                        default=str) + "\n")
            self._json.flush()

    def notice(self, message: str) -> None:
        self.notices.append(message)
        logger.info(message)
        self.event("notice", message=message)
        if not self.quiet:
            print(f"gs2m: {message}", file=sys.stderr, flush=True)

    def bar(self, total: Optional[int], desc: str, initial: int = 0, unit: str = "it") -> Any:
        from tqdm import tqdm  # type: ignore[import-untyped, unused-ignore]

        return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=self.quiet, dynamic_ncols=True,
                    file=sys.stderr, leave=True)

    @contextmanager
    def stage(self, name: str) -> Iterator[dict]:
        record: dict = {"name": name, "seconds": 0.0, "note": ""}
        self.event("stage_start", stage=name)
        start = time.perf_counter()
        try:
            yield record
        finally:
            record["seconds"] = round(time.perf_counter() - start, 2)
            self.stages.append(record)
            self.event("stage_end", stage=name, seconds=record["seconds"], note=record["note"])

    def close(self) -> None:
        if self._json is not None and self._json is not sys.stdout:
            self._json.close()
        self._json = None


@contextmanager
def library_log(path: Path, *, verbose: bool = False, quiet: bool = False) -> Iterator[None]:
    """Send what native code prints on the process's stdout and stderr (COLMAP's glog lines) to
    ``path`` for the duration, keeping gs2m's own output on the console.

    On a failure the log's last lines are shown (unless ``quiet``); with ``verbose`` nothing is
    redirected. An empty log file is removed, with its folder if that is left empty.
    """
    if verbose:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "ab") as log:
        try:
            with ExitStack() as stack:
                for fd, name in ((1, "stdout"), (2, "stderr")):
                    stack.enter_context(_redirect_fd(fd, name, log.fileno()))
                yield
        except BaseException:
            log.flush()
            lines = path.read_text(errors="replace").splitlines()
            tail = ([line for line in lines if line[:1] in "WEF"] or lines)[-_LOG_TAIL:]  # glog's warnings first
            if tail and not quiet:
                print(f"gs2m: the last messages of {path.name}:\n  " + "\n  ".join(tail), file=sys.stderr, flush=True)
            raise
    if path.stat().st_size == 0:
        path.unlink()
        with suppress(OSError):
            path.parent.rmdir()


#: Lines of a library log shown when a stage fails.
_LOG_TAIL = 15


@contextmanager
def _redirect_fd(fd: int, name: str, target: int) -> Iterator[None]:
    """Point file descriptor ``fd`` at ``target``; Python's ``sys.<name>``, when it writes to
    ``fd`` itself (a console, not a test's capture), moves to a copy of the old descriptor."""
    stream: TextIO = getattr(sys, name)
    stream.flush()
    saved = os.dup(fd)
    try:
        own = stream.fileno() == fd
    except (AttributeError, OSError, ValueError):  # a capture object without a descriptor
        own = False
    console = os.fdopen(os.dup(saved), "w", buffering=1, encoding=stream.encoding, errors="backslashreplace") if own else None
    os.dup2(target, fd)
    if console is not None:
        setattr(sys, name, console)
    try:
        yield
    finally:
        if console is not None:
            console.flush()
            setattr(sys, name, stream)
            console.close()
        os.dup2(saved, fd)
        os.close(saved)
