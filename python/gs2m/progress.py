"""What one run tells its user: notices, stage timings, progress bars and the JSON event log."""

from __future__ import annotations

import json
import logging
import sys
import time
from contextlib import contextmanager
from typing import Any, Iterator, Optional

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
