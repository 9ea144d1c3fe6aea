"""Record and replay MLLM answers, so a run can be reproduced offline.

A recording is a JSONL file, one line per call: the prompt's fingerprint
(SHA-256 over roles, texts and image bytes, plus the response schema), the
reply text, model and usage. No prompt text, image or credential is stored.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections import defaultdict, deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .chat import Prompt
from .errors import RecordingError, ReplayMissError
from .protocols import MLLM, Completion, Usage
from .records import StepRecord

__all__ = ["RecordingMLLM", "ReplayMLLM", "TraceMLLM", "TraceTagger", "prompt_key"]


def prompt_key(prompt: Prompt, response_schema: Mapping[str, Any] | None) -> str:
    """The key a recording files a call under: the prompt's fingerprint and the schema."""
    schema = json.dumps(response_schema, sort_keys=True) if response_schema is not None else "null"
    return hashlib.sha256((prompt.fingerprint() + "\x00" + schema).encode()).hexdigest()


class RecordingMLLM:
    """Wraps an MLLM and appends every answered call to ``path`` (JSONL).

    Calls that raise are not recorded (the exception propagates unchanged).
    Safe to share between threads.
    """

    def __init__(self, inner: MLLM, path: str | os.PathLike[str]) -> None:
        self.inner = inner
        self.path = Path(path)
        self._lock = threading.Lock()

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        completion = self.inner.complete(prompt, response_schema=response_schema)
        usage = completion.usage
        line = {
            "key": prompt_key(prompt, response_schema),
            "text": completion.text,
            "model": completion.model,
            "usage": None
            if usage is None
            else {
                "prompt_tokens": usage.prompt_tokens,
                "completion_tokens": usage.completion_tokens,
                "total_tokens": usage.total_tokens,
            },
        }
        with self._lock, self.path.open("a", encoding="utf-8") as file:
            file.write(json.dumps(line, ensure_ascii=False) + "\n")
        return completion

    def __repr__(self) -> str:
        return f"RecordingMLLM({self.inner!r}, {str(self.path)!r})"


class ReplayMLLM:
    """Answers from a recording made by :class:`RecordingMLLM`.

    The same prompt asked several times gets its recorded answers in order.

    Raises:
        RecordingError: the recording is malformed (at construction).
        ReplayMissError: on a prompt the recording does not hold (or holds no
            more answers for).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._answers: dict[str, deque[Completion]] = defaultdict(deque)
        self._lock = threading.Lock()
        for number, line in enumerate(self.path.read_text(encoding="utf-8").splitlines(), start=1):
            try:
                obj = json.loads(line)
                usage = None if obj["usage"] is None else Usage(**obj["usage"])
                self._answers[obj["key"]].append(Completion(obj["text"], obj["model"], usage))
            except (json.JSONDecodeError, KeyError, TypeError, ValueError, RecursionError) as err:
                raise RecordingError(
                    f"{self.path}:{number}: not a recorded MLLM call: {err}"
                ) from err

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        key = prompt_key(prompt, response_schema)
        with self._lock:
            answers = self._answers.get(key)
            if not answers:
                raise ReplayMissError(
                    f"{self.path}: no recorded answer for this prompt (fingerprint {key[:12]}); "
                    "the prompt, its images or the schema differ from the recorded run"
                )
            return answers.popleft()

    def __repr__(self) -> str:
        return f"ReplayMLLM({str(self.path)!r})"


class TraceMLLM:
    """Answers from a navigator trace: each step's recorded replies (re-asks included), in
    order, with their model and usage. A run on the same deterministic environment with the
    same settings then takes every decision it took (``fastsmartway eval --replay``).

    Raises:
        ReplayMissError: asked more often than the trace answered (the run diverged), or at a
            step whose model call failed when it was recorded (not replayable).
    """

    def __init__(self, records: Sequence[StepRecord]) -> None:
        self._answers: deque[Completion | str] = deque()
        for record in records:
            for i, text in enumerate(record.replies):
                # the step's usage is the sum over its attempts: all of it on the first
                usage = record.usage if i == 0 or record.usage is None else Usage()
                self._answers.append(Completion(text, record.model or "", usage))
            if not record.replies and (record.failure or "").startswith("mllm"):
                self._answers.append(f"step {record.index} failed when recorded: {record.failure}")
        self._lock = threading.Lock()

    def complete(
        self, prompt: Prompt, *, response_schema: Mapping[str, Any] | None = None
    ) -> Completion:
        with self._lock:
            if not self._answers:
                raise ReplayMissError("the trace holds no more replies: the replayed run diverged")
            answer = self._answers.popleft()
        if isinstance(answer, str):
            raise ReplayMissError(answer)
        return answer


class TraceTagger:
    """Object tags from a navigator trace, one step's tags per call, in order."""

    def __init__(self, records: Sequence[StepRecord]) -> None:
        self._tags = deque([list(map(list, r.tags)) for r in records if r.tags])

    def tag(self, images: Sequence[Any]) -> list[list[str]]:
        if not self._tags:
            raise ReplayMissError("the trace holds no more tags: the replayed run diverged")
        return self._tags.popleft()
