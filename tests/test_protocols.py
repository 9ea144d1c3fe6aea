"""Evaluation fidelity: DTW modes on the real ground truth, success presets, dense paths, costs,
the paper's motion profile, prompt fixes, Dask."""

from __future__ import annotations

import concurrent.futures
import math
from pathlib import Path

import numpy as np
import pytest
from fastdtw import fastdtw

import fake_env
import replies
from fastsmartway import AgentConfig, InvalidInputError, Move, Usage, sim
from fastsmartway.eval import evaluate, load_r2r_ce, metrics
from fastsmartway.eval.costs import PRICES, Price, cost_usd, price_for
from test_metrics import naive_dtw

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def episodes():
    return load_r2r_ce(DATA / "r2r_ce_opennav100.json.gz", DATA / "r2r_ce_opennav100_gt.json.gz")


def test_both_dtw_modes_on_the_real_ground_truth(episodes):
    """The 100 episodes: the sparse R2R path against the dense ground truth. Exact DTW equals the
    definition; fastdtw equals VLN-CE's own call and never undercuts the exact value."""
    gaps = []
    for episode in episodes[:40]:
        # an agent that walks straight from start to goal, 0.25 m a step, against the ground truth
        start, goal = np.array(episode.start_position), np.array(episode.goal_position)
        n = max(2, int(np.linalg.norm(goal - start) / 0.25) + 1)
        path = [tuple(start + (goal - start) * k / (n - 1)) for k in range(n)]
        ref = episode.gt_locations
        exact = metrics.dtw(path, ref)
        assert exact == pytest.approx(naive_dtw(path, ref), rel=1e-9)
        approx = metrics.dtw(path, ref, mode="fastdtw")
        direct, _ = fastdtw(
            np.array(path), np.array(ref), dist=lambda a, b: float(np.linalg.norm(a - b))
        )
        assert approx == pytest.approx(direct, rel=1e-12)
        assert approx >= exact - 1e-9
        gaps.append(approx - exact)
        n_exact = metrics.ndtw(path, ref)
        assert n_exact == pytest.approx(math.exp(-exact / (len(ref) * 3.0)))
        assert metrics.ndtw(path, ref, mode="fastdtw") <= n_exact + 1e-12
    assert min(gaps) >= -1e-9


def test_unknown_dtw_mode_is_rejected():
    with pytest.raises(InvalidInputError, match="mode"):
        metrics.dtw([(0, 0, 0)], [(0, 0, 0)], mode="slow")


@pytest.mark.parametrize(
    ("protocol", "ne", "stopped", "expected"),
    [
        ("vlnce", 3.0, True, 0.0),
        ("vlnce", 2.999, True, 1.0),
        ("smartway", 3.0, True, 1.0),
        ("smartway", 3.0, False, 0.0),
        ("opennav", 3.0, False, 1.0),
        ("opennav", 3.001, False, 0.0),
        ("real_robot", 2.0, True, 0.0),
        ("real_robot", 1.99, True, 1.0),
    ],
)
def test_success_presets_at_the_threshold(protocol, ne, stopped, expected):
    """Each preset's rule at exactly its threshold (< or <=, stop or not)."""
    rule = metrics.PROTOCOLS[protocol]
    value = metrics.success(ne, stopped, success_distance=rule.success_distance,
                            require_stop=rule.require_stop, inclusive=rule.inclusive)  # fmt: skip
    assert value == expected


def test_evaluate_applies_and_reports_the_preset():
    """evaluate(protocol=...) applies the rule; the report and its markdown name it."""
    eps = [fake_env.episode(1, 3.0 + 2.0)]  # forward 2 m of 5: NE exactly 3.0
    strict = evaluate(eps, fake_env.make_environment, fake_env.make_navigator, protocol="vlnce",
                      progress=False)  # fmt: skip
    lenient = evaluate(eps, fake_env.make_environment, fake_env.make_navigator,
                       protocol="smartway", progress=False)  # fmt: skip
    assert strict.rows[0].navigation_error == pytest.approx(3.0)
    assert strict.aggregate["success"]["mean"] == 0.0
    assert lenient.aggregate["success"]["mean"] == 1.0
    assert "success (smartway): NE <= 3 m and stop called" in lenient.markdown()
    with pytest.raises(InvalidInputError, match="protocol"):
        evaluate(
            eps, fake_env.make_environment, fake_env.make_navigator, protocol="x", progress=False
        )


def test_the_simulator_reports_a_dense_path_and_tl_is_its_length():
    """Dense positions at most 0.25 m apart; TL equals the sum of the dense segment lengths."""
    eps = sim.procedural_episodes(2, seed=3)
    from fastsmartway.factory import NavigatorFactory

    report = evaluate(eps, sim.ProceduralEnvironment, NavigatorFactory("oracle", AgentConfig(), {}),
                      workers=1, progress=False)  # fmt: skip
    for row in report.rows:
        points = np.array(row.positions)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        assert len(points) > row.steps
        assert steps.max() <= 0.25 + 1e-3
        assert row.path_length == pytest.approx(steps.sum(), abs=0.01)


def test_costs_from_the_price_table():
    """Cached input at its price, the rest at the input price, output at the output price."""
    usage = Usage(prompt_tokens=1_000_000, completion_tokens=100_000, total_tokens=1_100_000,
                  cached_tokens=400_000)  # fmt: skip
    assert cost_usd(usage, "gpt-4o") == pytest.approx(0.6 * 2.50 + 0.4 * 1.25 + 0.1 * 10.00)
    assert price_for("gpt-4o-2024-05-13") == PRICES["gpt-4o"]
    assert cost_usd(usage, "my-local-model") is None
    assert cost_usd(usage, "mine", {"mine": Price(1.0, 0.5, 2.0)}) == pytest.approx(0.6 + 0.2 + 0.2)
    with pytest.raises(InvalidInputError):
        Price(-1.0, 0.0, 0.0)


class PricedMLLM:
    """Answers the fake episode's script, reporting a priced model and usage."""

    def __init__(self):
        self.script = [replies.initial(1, 2.0), replies.step("E")]

    def complete(self, prompt, *, response_schema=None):
        from fastsmartway import Completion

        return Completion(self.script.pop(0), "gpt-4o", Usage(10_000, 1_000, 11_000))


def priced_navigator(env):
    from fastsmartway import Navigator

    return Navigator(PricedMLLM(), env.sensor, env.robot)


def test_report_costs_and_the_spending_cap():
    """Rows and the report carry dollars; max_cost_usd stops launching once reached."""
    eps = [fake_env.episode(i, 2.5) for i in range(1, 9)]
    report = evaluate(eps, fake_env.make_environment, priced_navigator, workers=1, progress=False)
    per_episode = 2 * (10_000 * 2.50 + 1_000 * 10.00) / 1e6
    assert report.rows[0].cost_usd == pytest.approx(per_episode)
    assert report.cost_usd["total"] == pytest.approx(8 * per_episode)
    assert "Cost: $" in report.markdown()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        capped = evaluate(eps, fake_env.make_environment, priced_navigator, executor=pool,
                          max_cost_usd=2.5 * per_episode, progress=False)  # fmt: skip
    assert 3 <= len(capped.rows) < 8
    assert capped.stopped is not None
    assert "spending cap" in capped.markdown()


def test_paper_motion_profile_executes_as_answered():
    """motion_profile='paper': a 3 m answer toward a wall 1 m away is sent as 3 m (simulators only)."""
    from fastsmartway import Navigator
    from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM, make_view

    sensor = FixedSensor([make_view(y, 1.0) for y in (30.0, 0.0, -30.0)])
    robot = RecordingRobot()
    script = [replies.initial(1, 0.5), replies.step("B", 1, 3.0, 90), replies.step("E")]
    Navigator(ScriptedMLLM(script), sensor, robot, config=AgentConfig(motion_profile="paper")).run(
        "Go."
    )
    assert robot.commands[1] == Move(90.0, 3.0)
    safe = RecordingRobot()
    Navigator(ScriptedMLLM(script), sensor, safe).run("Go.")
    assert safe.commands[1] == Move(90.0, 0.0)
    with pytest.raises(InvalidInputError, match="motion_profile"):
        AgentConfig(motion_profile="fast")


def test_prompt_fidelity_after_a_panorama_and_in_disambiguation():
    """The first frontal prompt says 'Step 1.' and 'Previous Selected Image: none'; the
    disambiguation prompt carries the confused step's Thought."""
    from fastsmartway import Navigator
    from fastsmartway.testing import FixedSensor, RecordingRobot, ScriptedMLLM

    confused = replies.step("A", 2, 1.0, confuse=True, thought="I cannot tell which door is meant.")
    mllm = ScriptedMLLM(
        [replies.initial(9, 1.0), confused, replies.disambiguation(2, 1.0), replies.step("E")]
    )
    Navigator(mllm, FixedSensor(), RecordingRobot()).run("Go through the door.")
    first_step = "".join(m.text for m in mllm.prompts[1].messages)
    assert "Step 1." in first_step
    assert "Previous Selected Image: none" in first_step
    disambiguation = "".join(m.text for m in mllm.prompts[2].messages)
    assert "I cannot tell which door is meant." in disambiguation
    last = "".join(m.text for m in mllm.prompts[3].messages)
    assert "Step 3." in last
    assert "Previous Selected Image: none" in last


def test_dask_runs_equal_the_thread_run_row_by_row():
    """A LocalCluster on 127.0.0.1 through Client.get_executor(): the same rows. Every port is
    the system's choice (the scheduler's HTTP server binds one even without a dashboard, 8787
    unless told otherwise), so the test runs beside anything else on the machine."""
    import distributed

    eps = [fake_env.episode(1, 2.5), fake_env.episode(2, 6.0, yaw_deg=90.0)]
    threads = evaluate(eps, fake_env.make_environment, fake_env.make_navigator, progress=False)
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                                       host="127.0.0.1", scheduler_port=0,
                                       dashboard_address="127.0.0.1:0")  # fmt: skip
    with cluster, distributed.Client(cluster) as client:
        dask = evaluate(eps, fake_env.make_environment, fake_env.make_navigator,
                        executor=client.get_executor(), progress=False)  # fmt: skip
    skip = {"perception_s", "inference_s", "step_total_s"}
    assert [r.model_dump(exclude=skip) for r in dask.rows] == [
        r.model_dump(exclude=skip) for r in threads.rows
    ]
