"""The evaluation runner: known geometry, threads vs processes, resume, failing environments, reports."""

from __future__ import annotations

import concurrent.futures
import json
import math
import multiprocessing

import pytest

import fake_env
from fastsmartway import BadResponseError, InvalidInputError, SimulatorError
from fastsmartway.eval import Report, evaluate


def episodes():
    return [
        fake_env.episode(1, 2.5),
        fake_env.episode(2, 6.0, yaw_deg=90.0),
        fake_env.episode(3, 4.5, yaw_deg=-45.0),
    ]


def test_known_geometry_gives_hand_computed_metrics():
    """Forward 2 m then stop: NE, SR, SPL, TL, OSR and nDTW as computed by hand."""
    report = evaluate(
        episodes(), fake_env.make_environment, fake_env.make_navigator, progress=False
    )
    rows = {row.episode_id: row for row in report.rows}
    first = rows["1"]
    assert first.error is None
    assert first.navigation_error == pytest.approx(0.5)
    assert first.success == 1.0
    assert first.path_length == pytest.approx(2.0)
    assert first.start_goal_distance == pytest.approx(2.5)
    assert first.spl == pytest.approx(1.0)  # d0 / max(d0, TL) = 2.5 / 2.5
    # de-duplicated path (0, 2) against gt (0, 1, 2, 2.5): DTW = 0 + 1 + 0 + 0.5 = 1.5
    assert first.ndtw == pytest.approx(math.exp(-1.5 / (4 * 3.0)))
    assert first.sdtw == pytest.approx(first.ndtw)
    second = rows["2"]
    assert second.navigation_error == pytest.approx(4.0)
    assert second.success == 0.0
    assert second.spl == 0.0
    assert second.oracle_success == 0.0
    assert report.aggregate["success"]["mean"] == pytest.approx(2 / 3)
    assert report.aggregate["navigation_error"]["mean"] == pytest.approx((0.5 + 4.0 + 2.5) / 3)
    assert report.finished == 3
    assert report.errors == 0


def test_threads_and_processes_give_identical_metrics():
    """A thread pool and a (spawned) process pool produce the same rows, positions included."""
    threads = evaluate(
        episodes(), fake_env.make_environment, fake_env.make_navigator, progress=False
    )
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=context) as pool:
        processes = evaluate(
            episodes(),
            fake_env.make_environment,
            fake_env.make_navigator,
            executor=pool,
            progress=False,
        )
    strip = lambda r: r.model_dump(exclude={"perception_s", "inference_s", "step_total_s"})  # noqa: E731
    assert [strip(r) for r in processes.rows] == [strip(r) for r in threads.rows]
    assert processes.aggregate == threads.aggregate


class CountingFactory:
    def __init__(self):
        self.calls = 0

    def __call__(self):
        self.calls += 1
        return fake_env.PlaneEnvironment()


def test_resume_skips_finished_episodes(tmp_path):
    """After an interruption (one row written, the next cut off), only the missing episodes run again."""
    results = tmp_path / "results.jsonl"
    full = evaluate(
        episodes(),
        fake_env.make_environment,
        fake_env.make_navigator,
        results_path=results,
        progress=False,
    )
    lines = results.read_text().splitlines()
    assert len(lines) == 1 + 3  # the settings line, then one row per episode
    assert json.loads(lines[0])["settings"]["episodes"] == ["1", "2", "3"]
    results.write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][: len(lines[2]) // 2])
    factory = CountingFactory()
    resumed = evaluate(
        episodes(), factory, fake_env.make_navigator, results_path=results, progress=False
    )
    assert factory.calls == 2
    assert [
        r.model_dump(exclude={"perception_s", "inference_s", "step_total_s"}) for r in resumed.rows
    ] == [r.model_dump(exclude={"perception_s", "inference_s", "step_total_s"}) for r in full.rows]
    again = CountingFactory()
    evaluate(episodes(), again, fake_env.make_navigator, results_path=results, progress=False)
    assert again.calls == 0


def test_an_environment_that_raises_mid_episode_is_recorded_and_others_go_on():
    """position() raising after the first move: that row has the error; the report counts it."""
    calls = {"n": 0}

    def mixed():
        calls["n"] += 1
        return fake_env.PlaneEnvironment(fail_at_move=1 if calls["n"] == 2 else None)

    report = evaluate(episodes(), mixed, fake_env.make_navigator, workers=1, progress=False)
    errors = [r for r in report.rows if r.error]
    assert len(errors) == 1
    assert "the tracker lost the robot" in errors[0].error
    assert report.errors == 1
    assert report.finished == 2
    assert len(errors[0].positions) == 1  # the start, before the failure


def test_repeated_runs_report_mean_and_std(tmp_path):
    """Four runs of the same episodes: per-metric mean and (here zero) spread; x100 in Markdown."""
    report = evaluate(
        episodes(), fake_env.make_environment, fake_env.make_navigator, runs=4, progress=False
    )
    assert report.runs == 4
    assert len(report.rows) == 12
    # three episodes: the bootstrap over episodes (their four runs together) spans all of [0, 1]
    assert report.aggregate["success"] == {"mean": pytest.approx(2 / 3), "std": 0.0,
                                           "ci95": [0.0, 1.0]}  # fmt: skip
    text = report.markdown()
    assert "| SR | 66.67 ± 0.00 [0.00, 100.00] |" in text
    assert "| NE (m) | 2.33 ± 0.00 [" in text
    assert "| perception |" in text
    json_path, md_path = report.write(tmp_path)
    assert Report.model_validate_json(json_path.read_text()) == report
    assert md_path.read_text() == text


def test_euclidean_fallback_and_success_variant_are_recorded():
    """The distance kind and the success rule used are part of the report."""
    report = evaluate(
        episodes(),
        fake_env.make_environment,
        fake_env.make_navigator,
        distance="euclidean",
        require_stop=False,
        inclusive=True,
        progress=False,
    )
    assert report.distance == "euclidean"
    assert all(r.distance == "euclidean" for r in report.rows)
    assert "NE <= 3 m" in report.markdown()
    assert report.rows[2].success == 1.0  # NE 2.5 <= 3


def test_bad_arguments():
    """No episodes, runs < 1, or an unknown distance are InvalidInputError."""
    with pytest.raises(InvalidInputError, match="episodes"):
        evaluate([], fake_env.make_environment, fake_env.make_navigator)
    with pytest.raises(InvalidInputError, match="runs"):
        evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator, runs=0)
    with pytest.raises(InvalidInputError, match="distance"):
        evaluate(
            episodes(), fake_env.make_environment, fake_env.make_navigator, distance="manhattan"
        )


def test_progress_bar_shows_running_sr(capsys):
    """With progress on, tqdm prints the episodes done and the running SR."""
    evaluate(episodes(), fake_env.make_environment, fake_env.make_navigator)
    err = capsys.readouterr().err
    assert "3/3" in err
    assert "SR=" in err


class _CutOffError(BadResponseError):
    """A provider's own kind of unusable answer (a subclass: the model answered)."""


class _BridgeDiedError(SimulatorError):
    """A simulator's own kind of failure (a subclass: the infrastructure's)."""


def _answers_unusably(env):
    from fastsmartway.testing import ScriptedMLLM

    return fake_env.Navigator(ScriptedMLLM([_CutOffError("cut off at max_tokens")] * 5),
                              env.sensor, env.robot)  # fmt: skip


class _SensorDies(fake_env.PlaneEnvironment):
    def __init__(self):
        super().__init__()

        class Dead:
            def observe(self, yaws):
                raise _BridgeDiedError("the bridge child exited with status 9")

        self.sensor = Dead()


def test_endings_are_decided_by_type_so_subclasses_count_as_their_base():
    """A model raising a subclass of BadResponseError is the agent's ending (scored, SR 0);
    a sensor raising a subclass of SimulatorError is the infrastructure's (an error row)."""
    report = evaluate(episodes()[:1], fake_env.make_environment, _answers_unusably,
                      progress=False)  # fmt: skip
    (row,) = report.rows
    assert row.error is None
    assert row.success == 0.0
    report = evaluate(episodes()[:1], _SensorDies, fake_env.make_navigator, progress=False)
    (row,) = report.rows
    assert row.error_type == "_BridgeDiedError"
    assert "the bridge child exited" in row.error
