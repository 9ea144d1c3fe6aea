"""Loading VLN-CE's R2R-CE episode and ground-truth files into :class:`~fastsmartway.Episode`.

Positions stay in habitat coordinates; the frame conversions live in
:mod:`fastsmartway.episode` (``docs/conventions.md``).
"""

from __future__ import annotations

import gzip
import json
import math
import os
from pathlib import Path
from typing import Any

from ..episode import Episode, Vec3
from ..errors import DatasetError

__all__ = ["load_r2r_ce"]


def _read_json(path: str | os.PathLike[str]) -> Any:
    file = Path(path)
    try:
        if file.suffix == ".gz":
            with gzip.open(file, "rt", encoding="utf-8") as handle:
                return json.load(handle)
        return json.loads(file.read_text(encoding="utf-8"))
    except OSError as err:
        raise DatasetError(f"{file}: cannot read: {err}") from err
    except (json.JSONDecodeError, UnicodeDecodeError, EOFError, gzip.BadGzipFile) as err:
        raise DatasetError(f"{file}: not a JSON file: {err}") from err


class _Fields:
    def __init__(self, file: Path, where: str, obj: Any) -> None:
        self.file, self.where, self.obj = file, where, obj
        if not isinstance(obj, dict):
            self.fail("", f"expected an object, got {type(obj).__name__}")

    def fail(self, key: str, message: str) -> None:
        at = f"{self.where}, key {key!r}" if key else self.where
        raise DatasetError(f"{self.file}: {at}: {message}")

    def get(self, key: str, kind: type | tuple[type, ...], optional: bool = False) -> Any:
        if key not in self.obj:
            if optional:
                return None
            self.fail(key, "missing")
        value = self.obj[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            names = (
                kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            )
            self.fail(key, f"expected {names}, got {type(value).__name__}")
        return value

    def vector(self, key: str, size: int, value: Any = None) -> tuple[float, ...]:
        value = self.get(key, list) if value is None else value
        if (
            not isinstance(value, list)
            or len(value) != size
            or not all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                for c in value
            )
        ):
            self.fail(key, f"expected {size} finite numbers, got {json.dumps(value)[:60]}")
        return tuple(float(c) for c in value)

    def vectors(self, key: str, value: Any = None) -> tuple[Vec3, ...]:
        value = self.get(key, list) if value is None else value
        if not isinstance(value, list) or not value:
            self.fail(key, "expected a non-empty list of 3-D positions")
        return tuple(self.vector(key, 3, item) for item in value)  # type: ignore[misc]


def load_r2r_ce(
    episodes_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str] | None = None,
    *,
    strict_gt: bool = True,
) -> list[Episode]:
    """Load VLN-CE episodes (``{split}.json[.gz]``) and, optionally, their ground truth
    (``{split}_gt.json[.gz]``, keyed by episode id, with ``locations``).

    With ``strict_gt`` (the default) ground truth for ids that are not among
    the episodes is an error; ``strict_gt=False`` ignores it (to load a subset,
    such as the 100 evaluation episodes, against a whole split's ground truth).

    Raises:
        DatasetError: a missing key or a wrong type, naming the file, the
            episode and the key; ground truth for an id that is not among the
            episodes; an episode without ground truth when a gt file is given.
    """
    file = Path(episodes_path)
    data = _Fields(file, "top level", _read_json(file))
    episodes = []
    seen: set[str] = set()
    for index, raw in enumerate(data.get("episodes", list)):
        episode = _episode(_Fields(file, f"episode #{index}", raw))
        if str(episode.episode_id) in seen:
            raise DatasetError(
                f"{file}: episode {episode.episode_id}, key 'episode_id': appears more than once"
            )
        seen.add(str(episode.episode_id))
        episodes.append(episode)
    return episodes if gt_path is None else _join_gt(episodes, file, Path(gt_path), strict_gt)


def _episode(fields: _Fields) -> Episode:
    """One episode of a VLN-CE file."""
    file = fields.file
    episode_id = fields.get("episode_id", (int, str))
    fields.where = f"episode {episode_id}"
    goals = fields.get("goals", list)
    if not goals:
        fields.fail("goals", "expected at least one goal")
    goal = _Fields(file, f"episode {episode_id}, goals[0]", goals[0])
    instruction = _Fields(
        file, f"episode {episode_id}, instruction", fields.get("instruction", dict)
    )
    info = fields.get("info", dict, optional=True) or {}
    geodesic = info.get("geodesic_distance")
    if geodesic is not None and (
        isinstance(geodesic, bool) or not isinstance(geodesic, (int, float))
    ):
        fields.fail("info", f"expected a numeric geodesic_distance, got {geodesic!r}")
    radius = goal.get("radius", (int, float), optional=True)
    return Episode(
        episode_id=episode_id,
        scene_id=fields.get("scene_id", str),
        start_position=fields.vector("start_position", 3),  # type: ignore[arg-type]
        start_rotation=fields.vector("start_rotation", 4),  # type: ignore[arg-type]
        goal_position=goal.vector("position", 3),  # type: ignore[arg-type]
        goal_radius=None if radius is None else float(radius),
        reference_path=fields.vectors("reference_path"),
        instruction=instruction.get("instruction_text", str),
        geodesic_distance=None if geodesic is None else float(geodesic),
        trajectory_id=fields.get("trajectory_id", int, optional=True),
    )


def _join_gt(episodes: list[Episode], file: Path, gt_file: Path, strict_gt: bool) -> list[Episode]:
    """The episodes with their ground-truth ``locations``."""
    gt = _read_json(gt_file)
    if not isinstance(gt, dict):
        raise DatasetError(
            f"{gt_file}: top level: expected an object keyed by episode id, got {type(gt).__name__}"
        )
    by_id = {str(e.episode_id): e for e in episodes}
    unknown = sorted(set(gt) - set(by_id), key=str)
    if unknown and strict_gt:
        raise DatasetError(
            f"{gt_file}: ground truth for episode ids that are not in {file.name}: {', '.join(unknown[:10])}"
            + (" ..." if len(unknown) > 10 else "")
        )
    out = []
    for episode in episodes:
        key = str(episode.episode_id)
        if key not in gt:
            raise DatasetError(f"{gt_file}: episode {key}: no ground truth")
        fields = _Fields(gt_file, f"episode {key}", gt[key])
        out.append(_with_gt(episode, fields.vectors("locations")))
    return out


def _with_gt(episode: Episode, locations: tuple[Vec3, ...]) -> Episode:
    import dataclasses

    return dataclasses.replace(episode, gt_locations=locations)
