"""Object tags as the paper has them: RAM behind a seam (a stand-in of the recognize-anything
package), the tagger's calls and cost in records, rows and the report, and the step prompt's
observed objects from the steps before (docs/evaluation.md, "the paper's protocol, and ours")."""

from __future__ import annotations

import json

import numpy as np
import pytest

import ram_standin
import replies
from fastsmartway import Completion, InvalidInputError, Navigator, Usage
from fastsmartway.tagger import MLLMTagger, RAMTagger
from fastsmartway.testing import RecordingRobot, ScriptedMLLM, make_view

RED = np.zeros((48, 64, 3), np.uint8)
RED[..., 0] = 220
GREEN = np.zeros((48, 64, 3), np.uint8)
GREEN[..., 1] = 220
GREY = np.full((48, 64, 3), 128, np.uint8)


def test_ram_loads_through_its_own_api_and_tags_each_image(monkeypatch, tmp_path, capsys):
    ram_standin.install(monkeypatch)
    weights = tmp_path / "ram_plus_swin_large_14m.pth"
    weights.write_bytes(b"\x80weights")
    tagger = RAMTagger.load(weights, device="cpu")
    assert tagger.tag([RED, GREEN, GREY]) == [["door", "wall"], ["plant", "floor"], []]
    out = capsys.readouterr()
    assert out.out == ""  # what the package prints while loading went to stderr
    assert "vit: swin_l" in out.err
    assert tagger.last_usage is None  # a local model: no tokens


def test_ram_load_errors_are_one_line_naming_the_weights(monkeypatch, tmp_path):
    with pytest.raises(InvalidInputError, match=r"no such file.*recognize-anything"):
        RAMTagger.load(tmp_path / "missing.pth", device="cpu")
    weights = tmp_path / "w.pth"
    weights.write_bytes(b"x")
    monkeypatch.setitem(__import__("sys").modules, "ram", None)  # not installed
    with pytest.raises(InvalidInputError, match="not on the package index"):
        RAMTagger.load(weights, device="cpu")
    ram_standin.install(monkeypatch)
    with pytest.raises(InvalidInputError, match="image_size: expected one of"):
        RAMTagger.load(weights, image_size=512, device="cpu")

    def broken(pretrained="", **kwargs):
        raise RuntimeError("PytorchStreamReader failed reading zip archive")

    monkeypatch.setattr(__import__("sys").modules["ram.models"], "ram_plus", broken)
    with pytest.raises(InvalidInputError, match=r"w\.pth: cannot load it: RuntimeError"):
        RAMTagger.load(weights, device="cpu")


class _UsageReporting(ScriptedMLLM):
    """A scripted MLLM that reports 100 tokens per completion (as a server would)."""

    def complete(self, prompt, *, response_schema=None):
        done = super().complete(prompt, response_schema=response_schema)
        return Completion(done.text, done.model, Usage(90, 10, 100))


def test_the_tagger_calls_and_tokens_are_in_the_records():
    tags = json.dumps({"Image 1": ["sofa"], "Image 2": ["door"], "Image 3": []})
    decisions = _UsageReporting([replies.initial(1, 1.0), replies.step("E")])
    tagging = _UsageReporting([json.dumps({f"Image {i}": [] for i in range(1, 13)}), tags])
    views = {12: [make_view(30.0 * i, 6.0) for i in range(12)],
             3: [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]}  # fmt: skip

    class Sensor:
        def observe(self, yaws):
            return views[len(yaws)]

    nav = Navigator(decisions, Sensor(), RecordingRobot(), tagger=MLLMTagger(tagging))
    result = nav.run("Go to the door.")
    assert [r.tagging_calls for r in result.records] == [1, 1]
    assert [r.tagging_usage.total_tokens for r in result.records] == [100, 100]
    assert [r.usage.total_tokens for r in result.records] == [100, 100]  # the decisions' own
    plain = Navigator(ScriptedMLLM([replies.initial(1, 1.0), replies.step("E")]), Sensor(),
                      RecordingRobot()).run("Go.")  # fmt: skip
    assert [r.tagging_calls for r in plain.records] == [0, 0]


def test_observed_objects_in_a_step_prompt_are_those_of_the_steps_before():
    """The paper's step input has the observed objects from the previous step; this step's tags
    go with its images (they were also merged into "observed objects so far")."""

    class Tagger:
        def __init__(self):
            self.step = 0

        def tag(self, images):
            self.step += 1
            return [[f"thing{self.step}"] for _ in images]

    mllm = ScriptedMLLM([replies.initial(1, 1.0), replies.step("A", 2, 0.5),
                         replies.step("A", 2, 0.5), replies.step("E")])  # fmt: skip
    views = {12: [make_view(30.0 * i, 6.0) for i in range(12)],
             3: [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]}  # fmt: skip

    class Sensor:
        def observe(self, yaws):
            return views[len(yaws)]

    Navigator(mllm, Sensor(), RecordingRobot(), tagger=Tagger()).run("Go to the door.")
    third = "".join(m.text for m in mllm.prompts[2])  # the second frontal step
    observed = next(line for line in third.splitlines() if line.startswith("- Observed objects"))
    assert "thing1" in observed
    assert "thing2" in observed
    assert "thing3" not in observed  # this step's own tags are not "observed so far" yet
    assert "thing3" in third  # ... they are shown with the images


def test_the_run_counts_the_taggers_tokens_and_the_report_says_so(tmp_path):
    import fake_env
    from fastsmartway.eval import evaluate
    from fastsmartway.eval.costs import Price

    tags = json.dumps({"Image 1": [], "Image 2": [], "Image 3": []})

    def navigator(env):
        decisions = _UsageReporting([replies.initial(1, 1.0), replies.step("E")], model="m")
        tagging = _UsageReporting([json.dumps({f"Image {i}": [] for i in range(1, 13)}), tags],
                                  model="m")  # fmt: skip
        return Navigator(decisions, env.sensor, env.robot, tagger=MLLMTagger(tagging))

    prices = {"m": Price(1.0, 1.0, 1.0)}
    report = evaluate([fake_env.episode(1, 2.5)], fake_env.make_environment, navigator,
                      progress=False, prices=prices, settings={"tagger": "mllm"})  # fmt: skip
    (row,) = report.rows
    assert row.tagging_calls == 2
    assert row.tagging_tokens == 200
    assert row.total_tokens == 400  # decisions and tags alike
    assert row.tagging_cost_usd == pytest.approx(200 / 1e6)
    assert row.cost_usd == pytest.approx(400 / 1e6)
    assert "Tagging (mllm): 2 calls, 200 tokens" in report.markdown()


def test_the_command_line_tagger_choices_fail_early(tmp_path, capsys):
    from fastsmartway import cli

    assert cli.main(["demo", "--tagger", "ram", "--out", str(tmp_path / "a")]) == 2
    assert "--tagger ram needs --ram-weights" in capsys.readouterr().err
    missing = str(tmp_path / "none.pth")
    assert cli.main(["demo", "--tagger", "ram", "--ram-weights", missing,
                     "--out", str(tmp_path / "b")]) == 2  # fmt: skip
    assert "none.pth: no such file" in capsys.readouterr().err
    assert cli.main(["demo", "--tagger", "none", "--out", str(tmp_path / "c")]) == 0


def test_the_demo_tags_with_ram(monkeypatch, tmp_path):
    from fastsmartway import cli
    from fastsmartway.factory import ram_tagger

    ram_standin.install(monkeypatch)
    ram_tagger.cache_clear()
    weights = tmp_path / "ram_swin_large_14m.pth"
    weights.write_bytes(b"w")
    out = tmp_path / "demo"
    assert cli.main(["demo", "--tagger", "ram", "--ram-variant", "ram", "--ram-weights",
                     str(weights), "--out", str(out)]) == 0  # fmt: skip
    ram_tagger.cache_clear()
    traces = list(out.rglob("*.jsonl"))
    assert traces
    header = json.loads(traces[0].read_text().splitlines()[0])
    assert header["tagger"] == "RAMTagger"
