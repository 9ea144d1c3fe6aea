"""Reproducing Table II as the paper ran it: both success rules in every report, the number of
runs said, the paper's motion for R2R-CE reproductions, the clamping sentence only when clamped."""

from __future__ import annotations

import argparse
import logging

import fake_env
from fastsmartway import AgentConfig
from fastsmartway.cli.common import agent_config as _config
from fastsmartway.eval import evaluate


def test_every_report_gives_both_rules_from_the_same_rows():
    """A stopless episode near the goal: success under Open-Nav's rule (no stop needed), not
    under VLN-CE's; the report gives both and names the headline rule and the runs."""
    from fastsmartway import Navigator
    from fastsmartway.testing import ScriptedMLLM

    def walk_without_stopping(env):
        import replies

        script = [replies.initial(1, 2.0)] + [replies.step("A", 2, 0.0)] * 3
        return Navigator(ScriptedMLLM(script), env.sensor, env.robot,
                         config=AgentConfig(max_steps=3, motion_profile="paper"))  # fmt: skip

    report = evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment,
                      walk_without_stopping, progress=False)  # fmt: skip
    assert report.rows[0].stop_called is False
    assert report.other_rules["vlnce"]["success"] == 0.0
    assert report.other_rules["opennav"]["success"] == 1.0
    text = report.markdown()
    assert "vlnce: SR 0.00" in text
    assert "opennav: SR 100.00" in text
    assert "The headline rule is vlnce." in text
    assert "multiplies its own success by the nDTW the headline rule measured" in text
    assert "Averaged over 1 run(s): the paper reports the mean of four runs" in text


def test_r2r_ce_reproductions_default_to_the_papers_motion(caplog):
    """`eval --dataset r2r-ce` runs the paper's motion unless --profile says otherwise; the
    procedural default stays safe, and evaluate() warns when a run is clamped."""
    flags = {
        "no_fpbr": False,
        "no_disambiguation": False,
        "max_steps": 20,
        "reply": "paper",
        "fpbr": None,
    }
    r2r = _config(argparse.Namespace(dataset="r2r-ce", profile=None, **flags))
    procedural = _config(argparse.Namespace(dataset="procedural", profile=None, **flags))
    chosen = _config(argparse.Namespace(dataset="r2r-ce", profile="safe", **flags))
    assert (r2r.motion_profile, procedural.motion_profile, chosen.motion_profile) == (
        "paper", "safe", "safe",
    )  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="fastsmartway.eval"):
        evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment, fake_env.make_navigator,
                 progress=False, settings={"config": AgentConfig().to_dict()})  # fmt: skip
    assert any("safe motion profile" in r.getMessage() for r in caplog.records)
