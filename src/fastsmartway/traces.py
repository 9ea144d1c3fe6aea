"""JSONL traces: a header, one line per step, a footer; written incrementally, read back into models.

Each line is flushed and synced as it is written, so a crash loses at most
the step in flight. :func:`read_trace` loads a trace, tolerating a damaged
last line (the step that was being written when the process died).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from .errors import TraceError
from .records import EpisodeResult, StepRecord

__all__ = ["FORMAT", "Trace", "TraceWriter", "read_trace"]

FORMAT = "fastsmartway-trace/1"


class TraceWriter:
    """Writes one episode's trace to ``path`` (created or truncated).

    Use as a context manager, or call :meth:`close`. Never receives secrets:
    it writes what the navigator gives it (config, instruction, records), none
    of which holds an API key.
    """

    def __init__(self, path: str | os.PathLike[str], header: dict[str, Any]) -> None:
        self.path = Path(path)
        self._file: IO[str] | None = self.path.open("w", encoding="utf-8")
        self._write({"type": "header", "format": FORMAT, **header})

    def _write(self, obj: dict[str, Any]) -> None:
        if self._file is None:
            raise TraceError(f"{self.path}: the trace is closed")
        self._file.write(json.dumps(obj, ensure_ascii=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def step(self, record: StepRecord) -> None:
        self._write({"type": "step", "record": record.model_dump(mode="json")})

    def result(self, result: EpisodeResult) -> None:
        summary = result.model_dump(mode="json", exclude={"records"})
        self._write({"type": "result", "result": summary})

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Trace:
    """A trace read back.

    Attributes:
        header: the header line (format, package version, instruction, config).
        records: the complete step records, in order.
        result: the episode result (its records restored), or None when the
            trace ends before the footer (the run was interrupted).
        truncated: the last line was damaged and skipped.
    """

    header: dict[str, Any]
    records: list[StepRecord]
    result: EpisodeResult | None
    truncated: bool

    @property
    def last_step(self) -> StepRecord | None:
        return self.records[-1] if self.records else None


def read_trace(path: str | os.PathLike[str]) -> Trace:
    """Load a trace written by :class:`TraceWriter`.

    Raises:
        TraceError: no header, a foreign format, or a damaged line that is not
            the last one.
    """
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines:
        raise TraceError(f"{path}: empty file, expected a fastsmartway trace")
    header: dict[str, Any] | None = None
    records: list[StepRecord] = []
    result: EpisodeResult | None = None
    truncated = False
    for number, line in enumerate(lines, start=1):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as err:
            if number == len(lines):
                truncated = True
                break
            raise TraceError(
                f"{path}:{number}: damaged line before the end of the trace: {err}"
            ) from err
        kind = obj.get("type") if isinstance(obj, dict) else None
        if number == 1:
            if kind != "header" or obj.get("format") != FORMAT:
                raise TraceError(f"{path}:1: expected a {FORMAT} header, got {line[:80]!r}")
            header = obj
        elif kind == "step":
            records.append(StepRecord.model_validate(obj["record"]))
        elif kind == "result":
            result = EpisodeResult.model_validate({**obj["result"], "records": records})
        else:
            raise TraceError(f"{path}:{number}: unknown line type {kind!r}")
    assert header is not None
    return Trace(header, records, result, truncated)
