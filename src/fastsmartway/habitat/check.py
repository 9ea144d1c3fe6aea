"""``fastsmartway habitat-check``: the adapter's conventions verified on the user's own habitat."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..camera import View
from ..describe import column_distances
from ..episode import Episode, habitat_forward, yaw_to_habitat_rotation
from .environment import HabitatEnvironment

__all__ = ["Check", "run_checks"]


@dataclass(frozen=True, slots=True)
class Check:
    """One convention: what was expected, what was measured, and whether they agree."""

    name: str
    expected: str
    measured: str
    ok: bool


def run_checks(env: HabitatEnvironment, episode: Episode) -> list[Check]:
    """Load ``episode``'s scene and check depth units, yaw sign, camera height, geodesic
    distance, the top-down view and the forward step on the real simulator (or a stand-in)."""
    env.reset(episode)
    view = env.observe([0.0])[0]
    return [
        *_depth_checks(env, episode, view),
        _yaw_check(env, episode),
        _height_check(env, view),
        _geodesic_check(env, episode),
        _top_down_check(env, episode),
        _step_check(env),
    ]


def _depth_checks(env: HabitatEnvironment, episode: Episode, view: View) -> list[Check]:
    checks: list[Check] = []
    start, rotation = list(episode.start_position), list(episode.start_rotation)
    # depth in metres: the describer's forward distance against the navmesh's free run ahead
    scan = column_distances(view)
    middle = scan.distance_m[len(scan.distance_m) // 2 - 2 : len(scan.distance_m) // 2 + 3]
    described = float(np.nanmin(middle)) if np.isfinite(middle).any() else math.nan
    forward = np.asarray(habitat_forward(rotation))
    free = _free_run(env, start, forward)
    assert view.depth is not None
    checks.append(Check(
        "depth is metres (not VLN-CE's [0, 1])",
        "largest depth > 1.5 m",
        f"largest {float(np.nanmax(np.where(np.isfinite(view.depth), view.depth, np.nan))):.2f} m",
        float(np.nanmax(np.where(np.isfinite(view.depth), view.depth, np.nan))) > 1.5,
    ))  # fmt: skip
    checks.append(Check(
        "forward distance: describer vs navmesh",
        "navmesh free run <= described obstacle + 0.5 m",
        f"described {described:.2f} m, navmesh free {free:.2f} m",
        not math.isnan(described) and free <= described + 0.5,
    ))  # fmt: skip
    return checks


def _free_run(env: HabitatEnvironment, start: list[float], forward: Any) -> float:
    """How far the navmesh lets the agent go straight ahead: ``try_step`` in 5 cm steps, up to
    10 m, stopping at the first step that does not end where it aimed (a real ``try_step``
    slides along a wall met at an angle, so one long step would overstate the free run)."""
    here = np.asarray(start, dtype=np.float64)
    for k in range(200):
        target = here + forward * 0.05
        reached = np.asarray(env.backend.try_step(list(here), list(target)), dtype=np.float64)
        if float(np.linalg.norm(reached - target)) > 0.005:
            return 0.05 * k + max(0.0, float(np.dot(reached - here, forward)))
        here = reached
    return 10.0


def _yaw_check(env: HabitatEnvironment, episode: Episode) -> Check:
    start, rotation = list(episode.start_position), list(episode.start_rotation)
    # yaw sign: the view at +90 (left) equals the view after turning the agent +90 (CCW)
    left = env.observe([90.0])[0]
    yaw = math.degrees(2.0 * math.atan2(rotation[1], rotation[3]))
    env.backend.set_agent_state(start, list(yaw_to_habitat_rotation(yaw + 90.0)))
    turned = env.observe([0.0])[0]
    env.backend.set_agent_state(start, rotation)
    assert left.depth is not None
    assert turned.depth is not None
    difference = float(np.nanmean(np.abs(np.nan_to_num(left.depth) - np.nan_to_num(turned.depth))))
    return Check(
        "yaw sign: view at +90 = agent turned +90 (CCW, left)",
        "mean depth difference < 0.05 m",
        f"{difference:.3f} m",
        difference < 0.05,
    )


def _height_check(env: HabitatEnvironment, view: View) -> Check:
    assert view.depth is not None
    # camera height: the floor in the lowest row of a level camera lies h / slope ahead
    k = env.depth_intrinsics
    bottom = view.depth[k.height - 1]
    floor = float(np.nanmedian(np.where(np.isfinite(bottom) & (bottom > 0), bottom, np.nan)))
    height = floor * (k.height - 1 - k.cy) / k.fy
    return Check(
        "camera height from the floor in the lowest row",
        f"{env.config.height_m:.2f} m +- 0.10",
        f"{height:.2f} m",
        abs(height - env.config.height_m) <= 0.10,
    )


def _geodesic_check(env: HabitatEnvironment, episode: Episode) -> Check:
    # geodesic distance against the episode's own
    measured = env.geodesic_distance(episode.start_position, episode.goal_position)
    given = episode.geodesic_distance or 0.0
    return Check(
        "start-goal geodesic vs the episode's info",
        "within 1%" if given else "(episode has none)",
        f"{measured:.3f} m vs {given:.3f} m" if given else f"{measured:.3f} m",
        (bool(given) and abs(measured - float(given)) <= 0.01 * float(given)) or not given,
    )


def _top_down_check(env: HabitatEnvironment, episode: Episode) -> Check:
    # the episode pages' map: the navmesh seen from above must hold the episode where it is
    from ..errors import SimulatorError

    expected = "the start and its floor's reference waypoints on the view's floor"
    try:
        view = env.top_down_view()
    except SimulatorError as err:
        return Check("top-down view (the pages' map)", expected, f"none: {err}", False)
    floor = [p for p in episode.reference_path if abs(p[1] - episode.start_position[1]) < 0.5]
    points = [episode.start_position, *floor]
    hits = sum(view.navigable_at(p) for p in points)
    return Check(
        "top-down view (the pages' map)", expected,
        f"{hits} of {len(points)} on it ({view.navigable.shape[0]} x {view.navigable.shape[1]} "
        f"at {view.meters_per_pixel:g} m)",
        hits == len(points),
    )  # fmt: skip


def _step_check(env: HabitatEnvironment) -> Check:
    # the forward step
    from ..protocols import Move

    before = np.asarray(env.position())
    result = env.execute(Move(0.0, env.config.forward_step_m))
    step = float(np.linalg.norm(np.asarray(env.position()) - before))
    return Check(
        "one forward step",
        f"{env.config.forward_step_m:.2f} m (or less, reported as a collision)",
        f"{step:.3f} m{' (collided)' if result.collided else ''}",
        abs(step - env.config.forward_step_m) < 0.01 or result.collided,
    )


def table(checks: list[Check], where: str) -> str:
    """The checks as a Markdown table."""
    lines = [
        f"habitat-check on {where}",
        "",
        "| check | expected | measured | ok |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {c.name} | {c.expected} | {c.measured} | {'yes' if c.ok else 'NO'} |" for c in checks
    ]
    return "\n".join(lines) + "\n"
