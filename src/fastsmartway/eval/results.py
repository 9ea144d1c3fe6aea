"""The results file of an evaluation: one JSON row per finished episode run after a settings
line, read back to resume (``docs/evaluation.md``, "Results files")."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from ..errors import DatasetError

__all__ = ["MAX_RESULTS_BYTES", "EpisodeRow", "ResultsFile", "differences"]

DistanceKind = Literal["geodesic", "euclidean"]

MAX_RESULTS_BYTES = 1024 * 1024 * 1024
"""The largest results file read back to resume (a guard against a wrong path)."""


class EpisodeRow(BaseModel):
    """One run of one episode: its metrics, or the error that stopped it."""

    model_config = ConfigDict(frozen=True)

    episode_id: str
    run: int = 0
    scene: str = ""
    error: str | None = None
    success: float | None = None
    spl: float | None = None
    ndtw: float | None = None
    sdtw: float | None = None
    oracle_success: float | None = None
    navigation_error: float | None = None
    path_length: float | None = None
    start_goal_distance: float | None = None
    stop_called: bool = False
    done_reason: str | None = None
    steps: int = 0
    decisions: int = 0
    perception_s: float = 0.0
    inference_s: float = 0.0
    step_total_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    total_tokens: int = 0
    cached_tokens: int = 0
    model: str | None = None
    cost_usd: float | None = None
    distance: DistanceKind = "geodesic"
    positions: list[list[float]] = Field(default_factory=list)

    @property
    def key(self) -> tuple[str, int]:
        return (self.episode_id, self.run)


def differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``"key: old then, new now"`` for each setting that differs."""
    keys = sorted(set(old) | set(new))
    return [
        f"{k}: {old.get(k)!r} then, {new.get(k)!r} now" for k in keys if old.get(k) != new.get(k)
    ]


class ResultsFile:
    """A results file: its settings line and rows, appended to as episodes finish.

    Use :meth:`open`, which checks the settings against an existing file (resume) or starts
    one, then :meth:`append` each row and :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._handle: Any = None

    def read(self) -> tuple[dict[str, Any] | None, list[EpisodeRow]]:
        """The settings header and the rows.

        A damaged last line (a row cut off by an interruption) is dropped, and a
        last line without its newline gets one, rewriting the file so that
        appending goes on cleanly; a damaged line before the last is an error.

        Raises:
            DatasetError: not a regular UTF-8 file, too large, or damaged before its end.
        """
        path = self.path
        if not path.exists():
            return None, []
        if not path.is_file():
            raise DatasetError(f"{path}: not a regular file; expected a results file (JSONL)")
        size = path.stat().st_size
        if size > MAX_RESULTS_BYTES:
            raise DatasetError(
                f"{path}: {size} bytes, over the {MAX_RESULTS_BYTES}-byte results limit"
            )
        with path.open("rb") as file:
            data = file.read(MAX_RESULTS_BYTES + 1)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as err:
            raise DatasetError(f"{path}: not UTF-8 text; expected a results file (JSONL)") from err
        settings, rows, damaged = self._parse(text)
        if damaged or (text and not text.endswith("\n")):
            self._rewrite(settings, rows)
        return settings, rows

    def _parse(self, text: str) -> tuple[dict[str, Any] | None, list[EpisodeRow], bool]:
        lines = text.splitlines()
        settings: dict[str, Any] | None = None
        rows: list[EpisodeRow] = []
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                if number == 1 and line.startswith('{"settings"'):
                    header = json.loads(line)
                    if not isinstance(header, dict) or not isinstance(header.get("settings"), dict):
                        raise ValueError("not a settings header")
                    settings = header["settings"]
                    continue
                rows.append(EpisodeRow.model_validate_json(line))
            except (ValueError, RecursionError) as err:
                if number != len(lines):
                    raise DatasetError(
                        f"{self.path}:{number}: damaged result row before the end of the file"
                    ) from err
                return settings, rows, True
        return settings, rows, False

    def _rewrite(self, settings: dict[str, Any] | None, rows: list[EpisodeRow]) -> None:
        head = [] if settings is None else [json.dumps({"settings": settings}) + "\n"]
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_text(
            "".join(head + [row.model_dump_json() + "\n" for row in rows]), encoding="utf-8"
        )
        os.replace(tmp, self.path)

    def open(self, settings: dict[str, Any], *, fresh: bool = False) -> list[EpisodeRow]:
        """Start appending: a new file records ``settings``; an existing one must have been
        written with the same settings (its episode list aside). Returns its rows.

        Raises:
            DatasetError: other settings, no settings line, or damage (see :meth:`read`).
        """
        if fresh and self.path.exists():
            self.path.unlink()
        previous, rows = self.read()
        if previous is None and rows:
            raise DatasetError(
                f"{self.path}: results without a settings line (an older format); pass "
                "fresh=True (--fresh) to start over"
            )
        if previous is not None:
            same = {k: previous.get(k) for k in settings if k != "episodes"}
            now = {k: v for k, v in settings.items() if k != "episodes"}
            if same != now or set(previous) - set(settings):
                changed = [
                    d for d in differences(previous, settings) if not d.startswith("episodes:")
                ]
                raise DatasetError(
                    f"{self.path}: written by a run with other settings ("
                    + "; ".join(changed)
                    + "); pass fresh=True (--fresh) to start over, or another results file"
                )
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"settings": settings}) + "\n", encoding="utf-8")
        self._handle = self.path.open("a", encoding="utf-8")
        return rows

    def append(self, row: EpisodeRow) -> None:
        """Write one row, flushed."""
        if self._handle is not None:
            self._handle.write(row.model_dump_json() + "\n")
            self._handle.flush()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
