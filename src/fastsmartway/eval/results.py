"""The results file of an evaluation: one JSON row per finished episode run after a settings
line, read back to resume (``docs/evaluation.md``, "Results files")."""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from .._checks import relative_parts
from ..errors import DatasetError
from ..scheduling import Scheduling

__all__ = ["FORMAT", "MAX_RESULTS_BYTES", "EpisodeRow", "ResultsFile", "differences", "file_stem"]

FORMAT = "fastsmartway-results/4"
"""The results-file format written: a settings line with this format, then one row a line.
Version 3: the settings' ``config`` is the agent's policy only (``AgentConfig``; the scheduling
settings ``structured_output``, ``tagging``, ``look_ahead`` are ``Scheduling``'s). Version 4:
a row may name the ``motion_profile`` its navigator ran under, and its trace is a file name made
safe from the episode id (:func:`file_stem`)."""

READABLE_FORMATS = ("fastsmartway-results/2", "fastsmartway-results/3", FORMAT)
"""The formats read (a version 2 file's ``config`` is read without its scheduling settings)."""

MAX_STEM_CHARS = 80
"""The longest file stem made from an episode id (longer ids are cut and hashed)."""

_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def file_stem(episode_id: str, run: int) -> str:
    """The file stem of an episode run's trace, map and page: ``<id>-run<run>`` when the id is
    a plain name (letters, digits, ``._-``, not starting with a dot, at most 80 characters);
    otherwise every other character replaced by ``_``, cut to 60 characters and followed by
    the first 12 hex digits of the id's SHA-256, so that no two ids share a stem and no stem
    holds a separator or ``..`` (``docs/evaluation.md``, "Files named from episode ids"). The
    row keeps both the id and the trace's name."""
    if _SAFE.fullmatch(episode_id) and len(episode_id) <= MAX_STEM_CHARS:
        return f"{episode_id}-run{run}"
    cleaned = re.sub(r"[^A-Za-z0-9._-]", "_", episode_id)[:60].lstrip(".") or "episode"
    digest = hashlib.sha256(episode_id.encode("utf-8", "surrogatepass")).hexdigest()[:12]
    return f"{cleaned}-{digest}-run{run}"


def _relative_file(value: str | None) -> str | None:
    """A trace a row names: a relative POSIX path with no ``..`` (a results file from elsewhere
    cannot point a reader outside its folder)."""
    if value is None:
        return None
    if relative_parts(value) is None:
        raise ValueError(
            f"trace: expected a relative path inside the eval's folder, got {value[:120]!r}"
        )
    return value


DistanceKind = Literal["geodesic", "euclidean"]

MAX_RESULTS_BYTES = 1024 * 1024 * 1024
"""The largest results file read back to resume (a guard against a wrong path)."""


Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
Metres = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
MaybeUnreachable = Annotated[float, Field(ge=0.0)]  # finite, or inf: no path to the goal
Count = Annotated[int, Field(ge=0)]
Seconds = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class EpisodeRow(BaseModel):
    """One run of one episode: its metrics, or the error that stopped it.

    Validated whenever it is made or read back: fractions in [0, 1], distances, seconds,
    tokens and dollars >= 0 and finite, except ``navigation_error`` and
    ``start_goal_distance``, which are infinite when the goal cannot be reached from where the
    agent ended (written as ``"Infinity"``). An error row (``error`` set) holds no metrics;
    ``error_type`` names the failure's class (``docs/evaluation.md``, the outcome table).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", ser_json_inf_nan="strings")

    episode_id: str
    run: Count = 0
    scene: str = ""
    error: str | None = None
    error_type: str | None = None
    success: Fraction | None = None
    spl: Fraction | None = None
    ndtw: Fraction | None = None
    sdtw: Fraction | None = None
    oracle_success: Fraction | None = None
    navigation_error: MaybeUnreachable | None = None
    path_length: Metres | None = None
    start_goal_distance: MaybeUnreachable | None = None
    episode_geodesic_m: Metres | None = None
    stop_called: bool = False
    done_reason: str | None = None
    steps: Count = 0
    decisions: Count = 0
    perception_s: Seconds = 0.0
    inference_s: Seconds = 0.0
    step_total_s: Seconds = 0.0
    prompt_tokens: Count = 0
    completion_tokens: Count = 0
    total_tokens: Count = 0
    cached_tokens: Count = 0
    usage_unknown_steps: Count = 0
    model: str | None = None
    cost_usd: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] | None = None
    tagging_calls: Count = 0
    tagging_tokens: Count = 0
    tagging_cost_usd: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] | None = 0.0
    distance: DistanceKind = "geodesic"
    trace: Annotated[str | None, AfterValidator(_relative_file)] = None
    motion_profile: str | None = None
    positions: list[list[float]] = Field(default_factory=list)
    endpoints: list[list[float]] = Field(default_factory=list)

    @model_validator(mode="after")
    def _complete(self) -> EpisodeRow:
        scored = [self.success, self.spl, self.ndtw, self.sdtw, self.oracle_success,
                  self.navigation_error, self.path_length]  # fmt: skip
        if self.error is None and any(v is None for v in scored):
            raise ValueError("a row without an error must hold every metric")
        if self.error is not None and any(v is not None for v in scored):
            raise ValueError("an error row holds no metrics")
        if self.cached_tokens > self.prompt_tokens:
            raise ValueError("cached_tokens exceeds prompt_tokens")
        return self

    @property
    def key(self) -> tuple[str, int]:
        return (self.episode_id, self.run)


def differences(old: Any, new: Any, path: str = "") -> list[str]:
    """``"path: old then, new now"`` for each setting that differs, nested settings by their
    dotted path (``config.max_steps: 4 then, 5 now``), each value shown in at most 80
    characters (a mismatch is one readable line, never the whole configuration twice)."""
    if isinstance(old, dict) and isinstance(new, dict):
        found: list[str] = []
        for key in sorted(set(old) | set(new), key=str):
            where = f"{path}.{key}" if path else str(key)
            found += differences(old.get(key, _ABSENT), new.get(key, _ABSENT), where)
        return found
    if old == new:
        return []
    return [f"{path or '(settings)'}: {_shown(old)} then, {_shown(new)} now"]


_ABSENT = object()


def _shown(value: Any) -> str:
    if value is _ABSENT:
        return "(absent)"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _header(settings: dict[str, Any]) -> str:
    return json.dumps({"format": FORMAT, "settings": settings}) + "\n"


class ResultsFile:
    """A results file: its settings line and rows, appended to as episodes finish.

    Use :meth:`open`, which checks the settings against an existing file (resume) or starts
    one, then :meth:`append` each row and :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._handle: Any = None
        self._lock_file: Any = None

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
        """Settings, rows, and whether the last line was cut off (no newline, not a row).

        Every complete line must be a valid row: a bad one is an error naming its line, never
        dropped. Only a last line the writer never finished (no newline) is dropped.
        """
        lines = text.split("\n")
        cut = lines.pop()  # "" when the text ends with a newline
        settings: dict[str, Any] | None = None
        rows: list[EpisodeRow] = []
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            if number == 1 and line.startswith("{"):
                settings = self._settings(line)
                if settings is not None:
                    continue
            rows.append(self._row(line, number))
        if cut.strip():
            try:
                rows.append(EpisodeRow.model_validate_json(cut))
            except (ValueError, RecursionError):
                return settings, rows, True  # the line being written when the run stopped
        return settings, rows, False

    def _settings(self, line: str) -> dict[str, Any] | None:
        try:
            header = json.loads(line)
        except (ValueError, RecursionError) as err:
            raise DatasetError(f"{self.path}:1: not a JSON line: {err}") from err
        if not isinstance(header, dict) or "settings" not in header:
            return None
        if header.get("format") not in READABLE_FORMATS or not isinstance(
            header.get("settings"), dict
        ):
            raise DatasetError(
                f"{self.path}:1: results of another format ({header.get('format')!r}, this "
                f"version reads {', '.join(READABLE_FORMATS)}); pass fresh=True (--fresh) or "
                "another results file"
            )
        settings: dict[str, Any] = header["settings"]
        if isinstance(settings.get("config"), dict):  # a version 2 file's scheduling keys
            settings = {**settings, "config": Scheduling.split_legacy(settings["config"])[0]}
        return settings

    def _row(self, line: str, number: int) -> EpisodeRow:
        try:
            return EpisodeRow.model_validate_json(line)
        except ValidationError as err:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or 'row'}: {e['msg']}"
                for e in err.errors(include_url=False)
            )
            raise DatasetError(
                f"{self.path}:{number}: not a valid result row: {problems}"
            ) from None
        except (ValueError, RecursionError) as err:
            raise DatasetError(f"{self.path}:{number}: not a valid result row: {err}") from None

    def _rewrite(self, settings: dict[str, Any] | None, rows: list[EpisodeRow]) -> None:
        head = [] if settings is None else [_header(settings)]
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_text(
            "".join(head + [row.model_dump_json() + "\n" for row in rows]), encoding="utf-8"
        )
        os.replace(tmp, self.path)

    created = False
    """Whether :meth:`open` started this file (new, or ``fresh``) rather than resuming it."""

    def open(self, settings: dict[str, Any], *, fresh: bool = False) -> list[EpisodeRow]:
        """Start appending: a new file records ``settings``; an existing one must have been
        written with the same settings (its episode list aside). Returns its rows.

        Raises:
            DatasetError: other settings, no settings line, or damage (see :meth:`read`).
        """
        self._lock()
        try:
            return self._start(settings, fresh)
        except BaseException:
            self.close()
            raise

    def _start(self, settings: dict[str, Any], fresh: bool) -> list[EpisodeRow]:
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
            self.path.write_text(_header(settings), encoding="utf-8")
            self.created = True
        self._handle = self.path.open("a", encoding="utf-8")
        return rows

    def append(self, row: EpisodeRow) -> None:
        """Write one row, flushed."""
        if self._handle is not None:
            self._handle.write(row.model_dump_json() + "\n")
            self._handle.flush()

    def _lock(self) -> None:
        """Hold an exclusive lock (a ``.lock`` file beside the results) until :meth:`close`:
        a second evaluation on the same file is refused, never interleaved."""
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        lock = self.path.with_name(self.path.name + ".lock").open("a+", encoding="utf-8")
        try:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "another process"
            lock.close()
            raise DatasetError(
                f"{self.path}: another evaluation ({holder}) is writing this results file; "
                "wait for it, or give this run another results file"
            ) from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"pid {os.getpid()}")
        lock.flush()
        self._lock_file = lock

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
        if self._lock_file is not None:
            self._lock_file.close()  # closing the file releases the lock
            self._lock_file = None
