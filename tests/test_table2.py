"""The paper's protocol, and ours (docs/evaluation.md): one test per row of that table that is a
rule of the package (the success rules, the motion profile and the runs note have their own
tests in test_evaluation.py, test_paid_run.py and test_phases.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import prompt_fixtures as fx
import replies
from fastsmartway import (
    AgentConfig,
    DescriberConfig,
    Intrinsics,
    Move,
    Navigator,
    PromptLibrary,
    View,
    describe_panorama,
)
from fastsmartway.eval import metrics
from fastsmartway.eval.runner import score_episode
from fastsmartway.eval.scoring import Scoring
from fastsmartway.phases import Phase
from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, make_view

# -- FPBR: the paper's prompt has no Prediction key and no Previous Prediction input ----------


def test_the_paper_literal_fpbr_keeps_the_reasoning_and_drops_the_prediction():
    library = PromptLibrary()
    literal = dataclasses.replace(fx.step_context(True, True), prediction=False)
    text = "".join(m.text for m in library.render_step(literal))
    carried = "".join(m.text for m in library.render_step(fx.step_context(True, True)))
    assert '"Prediction"' not in text
    assert "Previous Prediction" not in text
    assert "Predict future observations" in text  # the reasoning steps stay
    assert "Analyse the last action: compare what you see now with your Previous Thought" in text
    assert '"Prediction"' in carried
    assert "Previous Prediction" in carried


def test_a_paper_literal_run_asks_no_prediction_and_accepts_replies_without_one():
    config = AgentConfig(fpbr_prediction=False, obstacle_memory_steps=0)
    assert config.reply_rules(Phase.STEP, 3).fpbr is False
    mllm = ScriptedMLLM([replies.initial(1, 1.0), replies.step("A", 2, 1.0, fpbr=False),
                         replies.step("E", fpbr=False)])  # fmt: skip
    sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
    result = Navigator(mllm, sensor, RecordingRobot(), config=config).run("Go to the kitchen.")
    assert result.stop_called
    assert all(not r.problems for r in result.records)
    step_prompt = "".join(m.text for m in mllm.prompts[2])
    assert "Previous Prediction" not in step_prompt


def test_the_cli_reproduction_defaults_to_the_paper_literal_fpbr():
    from fastsmartway.cli import make_parser as _parser
    from fastsmartway.cli.common import agent_config as _config

    args = _parser().parse_args(["eval", "--dataset", "r2r-ce"])
    assert _config(args).fpbr_prediction is False
    assert _config(_parser().parse_args(["eval"])).fpbr_prediction is True
    forced = _parser().parse_args(["eval", "--dataset", "r2r-ce", "--fpbr", "carried"])
    assert _config(forced).fpbr_prediction is True


# -- the panorama crop: the central half of the width ----------------------------------------


def test_the_panorama_crop_is_the_papers_columns_64_to_192_of_256():
    """A wall whose left 64 and right 64 columns are near and whose central 128 are far: the
    sentence is the far value (the paper's [64, 192] crop; the earlier +-22.5 degrees took 106
    columns), and at another resolution the same fraction applies."""
    for width in (256, 640):
        k = Intrinsics.from_hfov(width, 8, 90.0)
        depth = np.full((8, width), 1.0, np.float32)
        quarter = width // 4
        depth[:, quarter : width - quarter] = 3.0
        view = View(depth=depth, intrinsics=k, yaw_deg=0.0, height_m=1.25)
        (direction,) = describe_panorama([view], DescriberConfig(bottom_half=False)).directions
        assert direction.azimuth_range_deg[1] == pytest.approx(26.565, abs=1e-3)
        cols = np.arange(quarter, width - quarter)
        rays = np.hypot(1.0, (cols - (width - 1) / 2) / k.fx)  # ground distance of a flat wall
        assert direction.distance_m == pytest.approx(float(np.mean(3.0 * rays)), rel=1e-5)
    angular = DescriberConfig(panorama_half_width_deg=22.5)
    (direction,) = describe_panorama([view], angular).directions
    assert direction.azimuth_range_deg == (-22.5, 22.5)


# -- SPL's shortest path: the environment's geodesic ------------------------------------------


class _Env:
    """A walkable plane whose geodesic is twice the straight line (a detour everywhere)."""

    def geodesic_distance(self, a, b):
        return 2.0 * math.dist(a, b)


def test_spl_uses_the_environments_geodesic_and_the_row_keeps_the_files():
    from test_habitat import r2r_episodes

    episode = dataclasses.replace(r2r_episodes((5,))[0], geodesic_distance=1.0)
    start = np.asarray(episode.start_position, float)
    goal = np.asarray(episode.goal_position, float)
    positions = [tuple(start), tuple(goal)]
    fields = score_episode(episode, _Env(), positions, True, Scoring.make("vlnce"))
    measured = 2.0 * float(np.linalg.norm(goal - start))
    assert fields["start_goal_distance"] == pytest.approx(measured)
    assert fields["episode_geodesic_m"] == 1.0
    # SPL = SR * d0 / max(d0, TL): with the environment's d0 the straight walk is efficient
    assert fields["spl"] == pytest.approx(1.0)


# -- each preset is a whole protocol ----------------------------------------------------------


def test_open_navs_preset_skips_deduplication_and_takes_osr_at_decision_endpoints():
    rule = metrics.PROTOCOLS["opennav"]
    assert rule.deduplicate is False
    assert rule.oracle_at == "decisions"
    assert "nDTW without de-duplication; OSR at decision endpoints" in rule.describe()
    vlnce = metrics.PROTOCOLS["vlnce"]
    assert (vlnce.deduplicate, vlnce.oracle_at) == (True, "path")
    path = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.5, 0.0, 0.0), (2.0, 0.0, 0.0)]
    reference = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)]
    # DTW 0.5 m with the repeat dropped, 1.0 m with it kept (it is 0.5 m off the reference)
    assert metrics.ndtw(path, reference) == pytest.approx(math.exp(-0.5 / 9.0))
    assert metrics.ndtw(path, reference, deduplicate=False) == pytest.approx(math.exp(-1.0 / 9.0))
    # OSR: the path passes the goal between two decision endpoints
    from fastsmartway.eval.scoring import score_path

    dense = [(0.0, 0.0, 0.0), (5.0, 0.0, 0.0), (10.0, 0.0, 0.0)]
    ends = [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)]
    goal = (5.0, 0.0, 0.0)
    args = (dense, dense, goal, False, 10.0, math.dist)
    assert score_path(*args, Scoring.make("vlnce"), ends).oracle_success == 1.0
    assert score_path(*args, Scoring.make("opennav"), ends).oracle_success == 0.0


def test_the_cli_reproduction_measures_ndtw_with_fastdtw():
    import fastsmartway.cli as cli

    args = cli.make_parser().parse_args(["eval", "--dataset", "r2r-ce"])
    assert args.dtw is None  # resolved by the command: fastdtw for r2r-ce
    assert cli.make_parser().parse_args(["eval", "--dtw", "exact"]).dtw == "exact"


# -- Open-Nav's high-to-low action ------------------------------------------------------------


def test_the_distance_is_floored_to_whole_steps_and_every_step_attempted(tmp_path):
    from fastsmartway.habitat import HabitatConfig, HabitatEnvironment
    from fastsmartway.habitat.standin import SimulatorBackend
    from test_habitat import r2r_episodes

    folder = tmp_path / "mp3d" / "proc-5"
    folder.mkdir(parents=True)
    (folder / "proc-5.glb").write_bytes(b"glTF")
    (folder / "proc-5.navmesh").write_bytes(b"navmesh")
    episode = r2r_episodes((5,))[0]

    class Counting(SimulatorBackend):
        steps = 0

        def try_step(self, start, end):
            Counting.steps += 1
            return super().try_step(start, end)

    env = HabitatEnvironment(Counting(), str(tmp_path))  # the defaults: Open-Nav's rule
    env.reset(episode)
    result = env.execute(Move(0.0, 0.6))
    if not result.collided:
        assert result.moved_m == pytest.approx(0.5, abs=1e-6)  # int(0.6 / 0.25) = 2 steps
    Counting.steps = 0
    into_wall = env.execute(Move(0.0, 30.0))  # far beyond any wall
    assert into_wall.collided
    assert Counting.steps == 120  # every one of the 120 steps attempted, sliding or not
    execute = HabitatEnvironment(SimulatorBackend(), str(tmp_path),
                                 HabitatConfig(forward_remainder="execute", stop_at_no_headway=True))  # fmt: skip
    execute.reset(episode)
    moved = execute.execute(Move(0.0, 0.6))
    if not moved.collided:
        assert moved.moved_m == pytest.approx(0.6, abs=1e-6)


def test_the_documented_reproduction_command_parses_as_the_papers_protocol():
    """docs/habitat.md's eval command, as written, selects every row's paper setting."""
    import re
    import shlex
    from pathlib import Path

    from fastsmartway.cli import make_parser as _parser
    from fastsmartway.cli.common import agent_config as _config

    text = (Path(__file__).resolve().parents[1] / "docs" / "habitat.md").read_text()
    command = next(c for c in re.findall(r"fastsmartway eval [^`]*?--max-cost-usd \d+", text))
    argv = shlex.split(command.replace("\\\n", " "))[1:]
    args = _parser().parse_args(argv)
    config = _config(args)
    assert (args.dataset, args.protocol, args.dtw, args.runs) == ("r2r-ce", "opennav", "fastdtw", 4)
    assert (args.tagger, args.forward_remainder) == ("ram", "floor")
    assert config.motion_profile == "paper"
    assert config.fpbr_prediction is False
