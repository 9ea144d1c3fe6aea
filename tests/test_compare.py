"""Intervals on every metric and paired comparisons of runs (docs/evaluation.md, "Intervals",
"Comparing runs"): checked against independent computations (Wilson by its formula, scipy's
bootstrap and binomial test), a known effect, the refusals, three folders, the ablation on
procedural episodes, and compare.html in Chromium."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from fastsmartway import cli
from fastsmartway.eval.intervals import bootstrap_ci, mcnemar_p, wilson_ci
from fastsmartway.eval.report import Report
from fastsmartway.eval.results import EpisodeRow
from fastsmartway.eval.scoring import Scoring
from test_viewer import ARGS, CHROMIUM, browser  # noqa: F401 - the module's browser fixture


def _row(episode, success, run=0, ne=None, error=None):
    ne = (0.5 if success else 6.0) if ne is None else ne
    fields = {} if error else {
        "success": float(success), "oracle_success": float(success), "spl": 0.8 * success,
        "ndtw": 0.5 + 0.4 * success, "sdtw": 0.7 * success, "navigation_error": ne,
        "path_length": 9.0 + episode % 3, "stop_called": True,
    }  # fmt: skip
    return EpisodeRow(episode_id=str(episode), run=run, scene="s", distance="geodesic",
                      error=error, error_type="SimulatorError" if error else None, **fields)  # fmt: skip


def _folder(tmp_path, name, rows, protocol="vlnce", settings=None):
    report = Report.from_rows(rows, Scoring.make(protocol), settings=settings or {})
    folder = tmp_path / name
    report.write(folder)
    return folder


def test_wilson_matches_its_formula_and_the_report_carries_it():
    """SR of one run: Wilson's score interval (z 1.96, no continuity correction) over the
    finished rows, in report.json's aggregate; the formula computed here independently."""
    k, n, z = 27, 100, 1.96
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson_ci(k, n) == pytest.approx((centre - half, centre + half), abs=1e-12)
    rows = [_row(i, i < k) for i in range(n)] + [_row(999, 0, error="bridge died")]
    report = Report.from_rows(rows, Scoring.make("vlnce"))
    assert report.aggregate["success"]["ci95"] == pytest.approx([centre - half, centre + half])
    assert report.aggregate["success"]["ci95"][0] <= report.aggregate["success"]["mean"]
    for metric in ("spl", "ndtw", "sdtw", "oracle_success", "navigation_error", "path_length"):
        low, high = report.aggregate[metric]["ci95"]
        assert low <= report.aggregate[metric]["mean"] <= high, metric
    md = report.markdown()
    low, high = (centre - half) * 100, (centre + half) * 100
    assert f"| SR | 27.00 [{low:.2f}, {high:.2f}] | 26.73 [" in md  # then errors as failures
    assert "two runs' SR must differ by about" in md


def test_the_bootstrap_agrees_with_scipys_and_keeps_an_episodes_runs_together():
    """The percentile bootstrap over episodes agrees with scipy.stats.bootstrap (percentile)
    within resampling noise; an episode's runs are resampled together, so duplicating every
    run does not narrow the interval."""
    rng = np.random.default_rng(7)
    values = rng.gamma(2.0, 2.0, 120)
    ours = bootstrap_ci([[v] for v in values])
    theirs = stats.bootstrap((values,), np.mean, confidence_level=0.95, method="percentile",
                             n_resamples=20000, random_state=3).confidence_interval  # fmt: skip
    assert ours[0] == pytest.approx(theirs.low, abs=0.08)
    assert ours[1] == pytest.approx(theirs.high, abs=0.08)
    assert bootstrap_ci([[v, v] for v in values]) == pytest.approx(ours)
    assert bootstrap_ci([[v] for v in values]) == ours  # seeded: the same rows, the same interval


def test_mcnemar_is_scipys_exact_binomial_test():
    """McNemar's p is the exact two-sided binomial test on the discordant pairs; 1 with none."""
    for a_only, b_only in ((0, 0), (3, 0), (7, 2), (10, 10), (1, 12), (40, 25)):
        expected = 1.0 if a_only + b_only == 0 else stats.binomtest(a_only, a_only + b_only).pvalue
        assert mcnemar_p(a_only, b_only) == pytest.approx(expected, rel=1e-12)


def test_a_known_effect_is_found_with_its_discordant_pairs(tmp_path, capsys):
    """k episodes flipped from success to failure: a_only = k, b_only = 0, the SR difference
    -k/n inside its interval, p = 2 / 2^k; compare.json's shape as the interface fixes it."""
    n, k = 40, 6
    a = _folder(tmp_path, "a", [_row(i, 1, ne=1.0) for i in range(n)])
    b = _folder(tmp_path, "b", [_row(i, int(i >= k), ne=1.0 + 0.1 * i) for i in range(n)])
    out = tmp_path / "out"
    assert cli.main(["compare", str(a), str(b), "-o", str(out)]) == 0
    result = json.loads((out / "compare.json").read_text())
    assert result["folders"] == [str(a), str(b)]
    assert result["pairs"] == n
    sr = result["metrics"]["success"]
    assert sr["a"] == 1.0
    assert sr["b"] == pytest.approx((n - k) / n)
    assert sr["diff"] == pytest.approx(-k / n)
    assert sr["ci95"][0] <= sr["diff"] <= sr["ci95"][1]
    assert sr["mcnemar"] == {"a_only": k, "b_only": 0, "p": pytest.approx(2 / 2**k)}
    for metric in result["metrics"].values():
        assert metric["ci95"][0] <= metric["diff"] <= metric["ci95"][1]
    assert (out / "compare.md").is_file()
    assert "McNemar (success): 6 episodes succeed only in A" in capsys.readouterr().out


def test_compare_refuses_other_episodes_and_other_rules_and_writes_nothing(tmp_path, capsys):
    """Other episode sets: exit 2, one line, no compare.json; --common compares the
    intersection and says how many it dropped; other success rules: refused even with --common."""
    a = _folder(tmp_path, "a", [_row(i, 1) for i in range(10)])
    b = _folder(tmp_path, "b", [_row(i, 0) for i in range(8)])
    out = tmp_path / "out"
    assert cli.main(["compare", str(a), str(b), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "hold other episodes" in err
    assert not (out / "compare.json").exists()
    assert cli.main(["compare", str(a), str(b), "--common", "-o", str(out)]) == 0
    result = json.loads((out / "compare.json").read_text())
    assert result["pairs"] == 8
    assert result["dropped"]["not_in_both"] == 2
    assert "2 rows not in both folders were dropped" in (out / "compare.md").read_text()
    other = _folder(tmp_path, "c", [_row(i, 0) for i in range(8)], protocol="opennav")
    (out / "compare.json").unlink()
    assert cli.main(["compare", str(a), str(other), "--common", "-o", str(out)]) == 2
    assert "other success rules" in capsys.readouterr().err
    assert not (out / "compare.json").exists()


def test_three_folders_are_each_compared_with_the_first_and_sampling_differences_said(tmp_path):
    """With three folders: one comparison each against the first, each naming its two folders;
    folders that differ in the model's sampling compare, with a note."""
    rows = [_row(i, i % 2) for i in range(10)]
    a = _folder(tmp_path, "a", rows, settings={"sampling": {"temperature": 0.0, "seed": 1}})
    b = _folder(tmp_path, "b", rows, settings={"sampling": {"temperature": 0.0, "seed": 1}})
    c = _folder(tmp_path, "c", rows, settings={"sampling": {"temperature": 0.7, "seed": None}})
    out = tmp_path / "out"
    assert cli.main(["compare", str(a), str(b), str(c), "-o", str(out)]) == 0
    result = json.loads((out / "compare.json").read_text())
    assert [x["folders"] for x in result["comparisons"]] == [[str(a), str(b)], [str(a), str(c)]]
    assert result["comparisons"][0]["metrics"]["success"]["mcnemar"]["p"] == 1.0
    assert not result["comparisons"][0]["notes"]
    assert "sampling differs" in result["comparisons"][1]["notes"][0]


def test_the_ablation_runs_four_arms_on_the_same_episodes_and_resumes(tmp_path):
    """--ablate fpbr,disambiguation: full, without FPBR, without Disambiguation, without both,
    each in OUT/<arm>/ recording its switches; compare.json has the full arm first; the same
    command again resumes every arm and adds no rows."""
    out = tmp_path / "abl"
    command = ["eval", "--episodes", "2", "--mllm", "random", "--no-progress", "--no-traces",
               "--out", str(out), "--ablate", "fpbr,disambiguation"]  # fmt: skip
    assert cli.main(command) == 0
    arms = ["full", "no-fpbr", "no-disambiguation", "no-fpbr-no-disambiguation"]
    switches = {}
    for arm in arms:
        lines = (out / arm / "results.jsonl").read_text().splitlines()
        config = json.loads(lines[0])["settings"]["config"]
        switches[arm] = (config["fpbr"], config["disambiguation"])
        assert len(lines) == 3
    assert switches == {"full": (True, True), "no-fpbr": (False, True),
                        "no-disambiguation": (True, False),
                        "no-fpbr-no-disambiguation": (False, False)}  # fmt: skip
    result = json.loads((out / "compare.json").read_text())
    assert result["folders"][0].endswith("full")
    assert len(result["comparisons"]) == 3
    assert cli.main(command) == 0
    for arm in arms:
        assert len((out / arm / "results.jsonl").read_text().splitlines()) == 3


def test_eval_seed_reaches_the_server_and_the_settings(tmp_path, monkeypatch):
    """--seed given: the model's requests carry it and the results' settings record the
    sampling (temperature, top_p, seed)."""
    from fake_server import FakeServer, navigation_reply

    with FakeServer() as server:
        server.responder = navigation_reply
        monkeypatch.setenv("OPENAI_BASE_URL", server.url)
        monkeypatch.setenv("OPENAI_API_KEY", "k")
        status = cli.main(["eval", "--episodes", "1", "--mllm", "openai", "--model", "m",
                           "--seed", "7", "--no-progress", "--no-preflight",
                           "--out", str(tmp_path)])  # fmt: skip
        bodies = [r["body"] for r in server.requests if r["body"]]
    assert status in (0, 1)
    assert bodies
    assert all(b.get("seed") == 7 for b in bodies)
    header = json.loads((tmp_path / "results.jsonl").read_text().splitlines()[0])
    assert header["settings"]["sampling"] == {"temperature": 0.0, "top_p": None, "seed": 7}


def test_compare_html_works_from_file_in_chromium(browser, tmp_path):  # noqa: F811
    """compare.html from file://: no console error, no request beyond file: and data:, the
    metric labels and the figures drawn."""
    a = _folder(tmp_path, "a", [_row(i, 1) for i in range(12)])
    b = _folder(tmp_path, "b", [_row(i, int(i % 3 > 0)) for i in range(12)])
    out = tmp_path / "out"
    assert cli.main(["compare", str(a), str(b), "-o", str(out)]) == 0
    page = browser.new_page()
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("request", lambda r: requests.append(r.url))
    page.goto((out / "compare.html").as_uri())
    text = page.inner_text("body")
    for label in ("SR", "SPL", "nDTW", "SDTW", "OSR", "NE (m)", "TL (m)", "McNemar"):
        assert label in text
    assert page.locator("svg").count() >= 1
    assert errors == []
    assert all(u.startswith(("file:", "data:")) for u in requests)
    page.close()


def test_the_command_line_lists_compare():
    """compare is in --help, with its flags."""
    done = subprocess.run([sys.executable, "-m", "fastsmartway.cli", "compare", "--help"],
                          capture_output=True, text=True, check=False)  # fmt: skip
    assert done.returncode == 0
    assert "--common" in done.stdout


def test_a_hostile_report_is_one_line_and_no_output(tmp_path, capsys):
    """A folder without report.json, one whose report.json is not a report (garbage, a list),
    or whose report.json is a FIFO: exit 2 with one line naming the file, nothing written."""
    import os

    good = _folder(tmp_path, "good", [_row(i, 1) for i in range(4)])
    cases = {"missing": None, "garbage": b"\x00\xff not json", "list": b"[1, 2, 3]", "fifo": "fifo"}
    for name, content in cases.items():
        folder = tmp_path / name
        folder.mkdir()
        if content == "fifo":
            os.mkfifo(folder / "report.json")
        elif content is not None:
            (folder / "report.json").write_bytes(content)
        out = tmp_path / f"out-{name}"
        assert cli.main(["compare", str(good), str(folder), "-o", str(out)]) == 2, name
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert str(folder) in err
        assert not out.exists()
