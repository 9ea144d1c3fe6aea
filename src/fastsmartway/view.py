"""One episode's trace as a self-contained static page (``fastsmartway view TRACE``).

The page needs no server, no network and no script from elsewhere: the images kept beside the
trace are embedded as data URIs, the style and the keyboard navigation are inline, so it opens
from ``file://`` anywhere (docs/viewer.md). Everything from the trace is HTML-escaped.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import stat
from pathlib import Path
from typing import Any

from ._checks import relative_parts
from ._html import STYLE as _STYLE, escape as _e
from .errors import TraceError
from .records import FORMAT, StepRecord, Trace, read_trace

__all__ = ["episode_page", "write_episode_page"]


_SCRIPT = """
(function(){
  var steps = Array.prototype.slice.call(document.querySelectorAll('section.step'));
  var at = 0;
  function go(i){
    if(!steps.length) return;
    at = Math.max(0, Math.min(steps.length - 1, i));
    steps.forEach(function(s, k){ s.classList.toggle('current', k === at); });
    history.replaceState(null, '', '#' + steps[at].id);
    steps[at].scrollIntoView({block: 'start'});
  }
  var start = steps.findIndex(function(s){ return '#' + s.id === location.hash; });
  go(start < 0 ? 0 : start);
  document.addEventListener('keydown', function(e){
    if(e.key === 'ArrowRight' || e.key === 'j'){ go(at + 1); e.preventDefault(); }
    if(e.key === 'ArrowLeft' || e.key === 'k'){ go(at - 1); e.preventDefault(); }
  });
})();
"""


MAX_IMAGE_BYTES = 8 * 1024 * 1024
"""The largest kept image a page embeds (a prompt's JPEG is tens of kilobytes)."""


def kept_image(trace_path: Path, name: str) -> bytes:
    """The bytes of an image a trace names, read only from the trace's own images folder
    (``<trace stem>.images/``): a relative name without ``..``, a regular file inside that
    folder once symlinks are resolved, at most :data:`MAX_IMAGE_BYTES`; opened without
    blocking, so that a FIFO or a device named by a hostile trace cannot hang or fill memory.

    Raises:
        TraceError: why the image is not one of the trace's own (the page shows it as a note).
    """
    folder = trace_path.with_suffix(".images")
    parts = relative_parts(name)
    if parts is None or len(parts) != 2 or parts[0] != folder.name:
        raise TraceError(f"{name[:120]!r} is not a file of the trace's images folder "
                         f"({folder.name}/)")  # fmt: skip
    try:
        resolved = (trace_path.parent / name).resolve(strict=True)
        inside = resolved.parent == folder.resolve(strict=True)
    except (OSError, RuntimeError) as err:
        raise TraceError(f"{name[:120]!r} is missing") from err
    if not inside:
        raise TraceError(f"{name[:120]!r} leads outside the trace's images folder")
    try:
        fd = os.open(resolved, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    except OSError as err:
        raise TraceError(f"{name[:120]!r} cannot be read ({err.strerror})") from err
    with os.fdopen(fd, "rb") as file:
        info = os.fstat(file.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise TraceError(f"{name[:120]!r} is not a regular file")
        if info.st_size > MAX_IMAGE_BYTES:
            raise TraceError(f"{name[:120]!r} is {info.st_size} bytes, over the "
                             f"{MAX_IMAGE_BYTES} an image may have")  # fmt: skip
        return file.read(MAX_IMAGE_BYTES + 1)[:MAX_IMAGE_BYTES]


def _image(trace_path: Path, ref: Any) -> str:
    """An ``<img>`` of a kept image, or a line saying why it cannot be shown."""
    try:
        data = kept_image(trace_path, str(ref.path))
    except TraceError as err:
        return f'<p class="warn">{_e(ref.label)}: {_e(err)}</p>'
    if hashlib.sha256(data).hexdigest() != ref.sha256:
        return f'<p class="warn">{_e(ref.label)}: {_e(ref.path)} differs from the recorded one</p>'
    uri = "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")
    return f'<img src="{uri}" alt="{_e(ref.label)}">'


def _views(trace_path: Path, record: StepRecord) -> str:
    if not record.images:
        return '<p class="note">No images kept for this step (the run kept none: --images).</p>'
    figures = []
    for k, ref in enumerate(record.images):
        tags = record.tags[k] if k < len(record.tags) else []
        names = ", ".join(tags) if tags else "no objects recognised"
        figures.append(f"<figure>{_image(trace_path, ref)}<figcaption>{_e(ref.label)}"
                       f'<div class="tags">{_e(names)}</div></figcaption></figure>')  # fmt: skip
    return f'<div class="views">{"".join(figures)}</div>'


def _rows(pairs: list[tuple[str, Any]]) -> str:
    cells = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in pairs)
    return f"<table>{cells}</table>"


def _decision(dumped: dict[str, Any]) -> str:
    decision = dumped.get("decision")
    if not isinstance(decision, dict):
        return f'<p class="problem">No decision: {_e(dumped.get("failure") or "none")}</p>'
    keys = ("Selected Image", "Action Option", "Degree", "Safe Distance", "Confuse", "Thought",
            "Prediction")  # fmt: skip
    return _rows([(k, decision[k]) for k in keys if k in decision])


def _step(trace_path: Path, record: StepRecord, path_map: str = "") -> str:
    dumped = record.model_dump(mode="json")
    parts = [f'<section class="step" id="step-{record.index}">',
             f"<h2>Step {record.index} &middot; {_e(record.phase)}</h2>",
             _views(trace_path, record), path_map]  # fmt: skip
    if record.sentences:
        items = "".join(f"<li>{_e(s)}</li>" for s in record.sentences)
        parts.append(f'<ul class="sentences">{items}</ul>')
    parts.append(_decision(dumped))
    for attempt, problems in enumerate(record.problems, start=1):
        listed = "; ".join(problems)
        parts.append(f'<div class="problem">Reply {attempt} unusable, re-asked: {_e(listed)}</div>')
    facts: list[tuple[str, Any]] = []
    if record.command is not None:
        facts.append(("command", json.dumps(dumped.get("command"))))
    for clamp in dumped.get("clamps") or []:
        facts.append(("clamp", json.dumps(clamp)))
    if record.motion is not None:
        m = record.motion
        facts.append(("motion", f"turned {m.turned_deg:.1f} deg, moved {m.moved_m:.2f} m"
                      + (", collided" if m.collided else "")))  # fmt: skip
    t = record.timings
    facts.append(("seconds", f"perception {t.perception:.2f}, describe {t.describe:.3f}, tagging "
                  f"{t.tagging:.2f}, inference {t.inference:.2f}, total {t.total:.2f}"))  # fmt: skip
    if record.usage is not None:
        facts.append(("tokens", f"{record.usage.prompt_tokens} in, "
                      f"{record.usage.completion_tokens} out"))  # fmt: skip
    parts.append(_rows(facts))
    parts.extend(f'<p class="note">{_e(n)}</p>' for n in record.notes)
    for k, reply in enumerate(record.replies, start=1):
        parts.append(f"<details><summary>Raw reply {k}</summary><pre>{_e(reply)}</pre></details>")
    parts.append("</section>")
    return "\n".join(parts)


def _progress(records: list[StepRecord]) -> str:
    """The subgoals' status after each decision, as a table (rows: subgoals)."""
    columns: list[tuple[int, dict[str, str]]] = []
    for record in records:
        decision = record.model_dump(mode="json").get("decision")
        if not isinstance(decision, dict):
            continue
        progress = decision.get("Instruction Progress")
        if progress is None and isinstance(decision.get("Updated History"), dict):
            progress = decision["Updated History"].get("Instruction Progress")
        if isinstance(progress, list):
            columns.append((record.index, {str(p.get("Subgoal")): str(p.get("Status"))
                                           for p in progress if isinstance(p, dict)}))  # fmt: skip
    if not columns:
        return ""
    subgoals: list[str] = []
    for _, statuses in columns:
        subgoals += [s for s in statuses if s not in subgoals]
    head = "".join(f"<th>{i}</th>" for i, _ in columns)
    rows = []
    for goal in subgoals:
        cells, last = [], ""
        for _, statuses in columns:
            last = statuses.get(goal, last)  # the lean profile lists only the changes
            cells.append(f'<td class="status-{_e(last)}">{_e(last)}</td>')
        rows.append(f"<tr><th>{_e(goal)}</th>{''.join(cells)}</tr>")
    return f"<h2>Subgoals after each step</h2><table><tr><th>subgoal</th>{head}</tr>{''.join(rows)}</table>"


class _MapSource:
    """What the trace's maps are drawn from: the built-in simulator's scene (``<trace
    stem>.scene.json``, which eval writes per procedural trace, or the folder's ``scene.json``,
    the demo's) and the episode's map file (``<trace stem>.map.npz``: the episode, the dense
    path and, from habitat, the navigable area); and what the page says about them."""

    def __init__(self, trace_path: Path, scene_file: Path | None = None) -> None:
        from .episode import habitat_to_world
        from .sim import Scene
        from .topdown import read_episode_map

        self.scene: Any = None
        self.episode_map: Any = None
        self.world_path: list[tuple[float, float]] = []  # the map file's dense path, world X, Y
        self.notes: list[str] = []
        folder = trace_path.parent
        if scene_file is None or not scene_file.is_file():
            scene_file = folder / "scene.json"
        if scene_file.is_file():
            try:
                self.scene = Scene.from_json(scene_file.read_text(encoding="utf-8"))
            except Exception as err:  # a foreign or damaged scene file: the page says so
                self.notes.append(f'<p class="warn">The scene {_e(scene_file)}: {_e(err)}</p>')
        map_file = trace_path.with_suffix(".map.npz")
        if map_file.is_file():
            try:
                self.episode_map = read_episode_map(map_file)
            except Exception as err:  # TraceError, or numpy's own on a damaged archive
                self.notes.append(f'<p class="warn">The map file: {_e(err)}</p>')
            else:
                self.world_path = [habitat_to_world(p)[:2] for p in self.episode_map.path]
        if self.scene is None and self.episode_map is not None and self.episode_map.view is None:
            self.notes.append(f'<p class="note">The map shows the paths on no floor plan: '
                              f"{_e(self.episode_map.why_no_view)}.</p>")  # fmt: skip
        if self.scene is None and self.episode_map is None:
            self.notes.append('<p class="note">No top-down map: neither a map file (<code>'
                              f"{_e(map_file.name)}</code>: eval writes one for each episode that "
                              "did not end on an error) "
                              "nor a scene beside the trace.</p>")  # fmt: skip

    @property
    def drawable(self) -> bool:
        return self.scene is not None or self.episode_map is not None

    def path_after(self, step: int) -> list[tuple[float, float]] | None:
        """The dense path up to the end of ``step`` in the world plane, if the map file knows."""
        dense = None if self.episode_map is None else self.episode_map.path_after(step)
        return None if dense is None else self.world_path[: len(dense)]

    def uri(self, poses: list[tuple[float, float]], title: str, pixels_per_m: int) -> str:
        """A map with ``poses`` (world ``(X, Y)``) as the agent's path, as a PNG data URI (small
        ones without the legend)."""
        import io

        from .sim.maps import draw_episode_map, draw_map

        png = io.BytesIO()
        legend = pixels_per_m >= 30
        if self.scene is not None:
            draw_map(self.scene, png, episode=self.episode_map, agent_path=poses, title=title,
                     pixels_per_m=pixels_per_m, legend=legend)  # fmt: skip
        else:
            draw_episode_map(self.episode_map, png, agent_path=poses, title=title,
                             pixels_per_m=pixels_per_m, legend=legend)  # fmt: skip
        return "data:image/png;base64," + base64.b64encode(png.getvalue()).decode("ascii")


def _maps(trace: Trace, source: _MapSource) -> tuple[str, dict[int, str]]:
    """The whole path's map, and per step the map of the path so far: the dense path up to
    the step's end where the map file says where that is, else the robot's reported poses."""
    notes = "".join(source.notes)
    if not source.drawable:
        return notes, {}
    poses: list[tuple[float, float]] = []
    per_step: dict[int, str] = {}
    for record in trace.records:
        if record.pose is not None:
            poses.append((record.pose.x, record.pose.y))
        so_far = source.path_after(record.index)
        if so_far is not None or poses:
            path = list(poses) if so_far is None else so_far
            uri = source.uri(path, f"After step {record.index}", 16)
            per_step[record.index] = f'<img class="map-step" src="{uri}" alt="the path so far">'
    dense = len(source.world_path) > 1
    if len(poses) < 2 and not dense:
        return notes + '<p class="note">No top-down map: the robot reported no poses.</p>', per_step
    title = "The path taken (every position recorded)" if dense else "The path the robot reported"
    uri = source.uri(source.world_path if dense else poses, title, 40)
    whole = f'<h2>Map</h2>{notes}<img class="map" src="{uri}" alt="top-down map with the path">'
    return whole, per_step


def episode_page(trace: Trace, trace_path: Path, scene_file: Path | None = None) -> str:
    """The page of a trace read back from ``trace_path`` (its images, scene and map file are
    found beside it); ``scene_file`` the built-in simulator's scene, for the map."""
    header = trace.header
    result = trace.result
    outcome = "unfinished (the trace has no result line)"
    if result is not None:
        outcome = f"{result.done_reason}; stop called: {result.stop_called}"
    banner = ""
    if header.get("format") != FORMAT:
        banner = (f'<p class="warn">This trace is in format {_e(header.get("format"))}, not '
                  f"{_e(FORMAT)}: its steps are shown; kept images, tagger calls and some "
                  "fields are newer than it.</p>")  # fmt: skip
    if trace.truncated:
        banner += '<p class="warn">The trace\'s last line was cut off; it is left out.</p>'
    config = header.get("config") or {}
    whole, per_step = _maps(trace, _MapSource(trace_path, scene_file))
    steps = "\n".join(_step(trace_path, r, per_step.get(r.index, "")) for r in trace.records)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>fastsmartway episode: {_e(header.get("instruction", ""))[:80]}</title>
<style>{_STYLE}</style></head>
<body><header><h1>{_e(header.get("instruction", "(no instruction in the header)"))}</h1>
<p>Outcome: {_e(outcome)}. {len(trace.records)} steps. MLLM: {_e(header.get("mllm", "?"))},
tagger: {_e(header.get("tagger", "?"))}, motion profile: {_e(config.get("motion_profile", "?"))}.</p>
<nav class="keys">Keys: &rarr; or j next step, &larr; or k previous step.</nav></header>
<main>{banner}{_progress(trace.records)}
{steps}
{whole}
</main><script>{_SCRIPT}</script></body></html>
"""


def write_episode_page(trace_path: str | Path, out: str | Path | None = None) -> Path:
    """Write the page of the trace at ``trace_path`` (by default beside it, ``.html``).

    Raises:
        TraceError: the trace cannot be read.
    """
    path = Path(trace_path)
    page = Path(out) if out is not None else path.with_suffix(".html")
    scene = path.with_suffix(".scene.json")
    page.write_text(episode_page(read_trace(path), path, scene), encoding="utf-8")
    return page


def __getattr__(name: str) -> Any:  # the evaluation's pages moved to fastsmartway.report_page
    if name in ("report_page", "write_report_pages", "compare_page", "write_compare_page"):
        from . import report_page

        return getattr(report_page, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
