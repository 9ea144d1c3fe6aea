"""The episode page in a real browser: Debian's Chromium, headless, driven by playwright from
``file://`` (docs/viewer.md). Skipped only where Chromium cannot run; ``.ci/run`` installs it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from fastsmartway import cli

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-default-apps", "--disable-sync",
        "--no-first-run", "--metrics-recording-only"]  # fmt: skip


@pytest.fixture(scope="module")
def browser():
    playwright = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip("no Chromium here (.ci/run installs Debian's chromium)")
    with playwright.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert cli.main(["demo", "--seed", "3", "--out", str(out)]) == 0
    assert cli.main(["view", str(out / "trace.jsonl")]) == 0
    return out


def test_the_demo_keeps_its_prompt_images_beside_the_trace(demo):
    import hashlib

    from fastsmartway.records import read_trace

    trace = read_trace(demo / "trace.jsonl")
    for record in trace.records:
        assert len(record.images) == (12 if record.phase != "step" else 3)
        for ref in record.images:
            data = (demo / ref.path).read_bytes()
            assert data[:2] == b"\xff\xd8"  # a JPEG
            assert hashlib.sha256(data).hexdigest() == ref.sha256


def test_the_episode_page_works_from_file_in_chromium(browser, demo, tmp_path):
    from fastsmartway.records import read_trace

    steps = len(read_trace(demo / "trace.jsonl").records)
    page = browser.new_page()
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto((demo / "trace.html").as_uri())
    page.wait_for_load_state("load")
    assert errors == []
    assert all(url.startswith(("file:", "data:")) for url in requests)  # nothing from the net
    assert page.locator("section.step").count() == steps
    assert page.locator("img.map").count() == 1  # the demo's scene.json: the top-down map
    assert page.locator("section.step img.map-step").count() == steps  # the path so far, per step
    widths = page.eval_on_selector_all("img", "imgs => imgs.map(i => i.complete && i.naturalWidth)")
    assert widths
    assert all(w > 0 for w in widths)
    assert page.evaluate("location.hash") == "#step-0"
    page.keyboard.press("ArrowRight")
    assert page.evaluate("location.hash") == "#step-1"
    assert page.locator("section.step.current").get_attribute("id") == "step-1"
    page.keyboard.press("k")
    assert page.evaluate("location.hash") == "#step-0"
    page.screenshot(path=str(tmp_path / "episode.png"), full_page=False)
    assert (tmp_path / "episode.png").stat().st_size > 10_000
    page.close()


def test_an_older_trace_says_what_it_cannot_show(demo, tmp_path):
    import json

    lines = (demo / "trace.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    header["format"] = "fastsmartway-trace/2"
    old = tmp_path / "old.jsonl"
    steps = []
    for line in lines[1:]:
        obj = json.loads(line)
        if obj.get("type") == "step":
            obj["record"].pop("images", None)
        steps.append(json.dumps(obj))
    old.write_text("\n".join([json.dumps(header), *steps]) + "\n")
    assert cli.main(["view", str(old), "-o", str(tmp_path / "old.html")]) == 0
    text = (tmp_path / "old.html").read_text()
    assert "This trace is in format fastsmartway-trace/2" in text
    assert "No images kept for this step" in text


def test_the_map_has_a_title_band_a_legend_and_unclipped_labels(tmp_path):
    """A title band with the outcome, a legend band, a scale bar; a label at the image's edge is
    moved inside it rather than cut."""
    from PIL import Image, ImageDraw

    from fastsmartway import sim
    from fastsmartway.sim import maps

    scene = sim.generate_scene(3)
    episode = sim.generate_episode(scene, 3)
    maps.draw_map(scene, tmp_path / "map.png", episode=episode, title="Episode 3: success")
    with Image.open(tmp_path / "map.png") as image:
        rgb = image.convert("RGB")
        assert rgb.getpixel((2, 2)) == (32, 48, 60)  # the title band
        assert rgb.getpixel((2, rgb.height - 2)) == (245, 245, 245)  # the legend band
    canvas = Image.new("RGB", (100, 40), "white")
    draw = ImageDraw.Draw(canvas)
    maps._label(draw, (98.0, 20.0), "refrigerator", canvas.size, font=maps.font(11), fill="black")
    box = canvas.convert("L").point(lambda v: 255 if v < 128 else 0).getbbox()
    assert box is not None
    assert box[2] < 100  # the text's right edge is inside the image


def test_plot_ticks_are_round_numbers():
    from fastsmartway.sim.maps import nice_step

    assert [nice_step(v) for v in (1.9, 4.2, 10.0, 37.0, 0.3)] == [0.5, 1.0, 2.0, 10.0, 0.1]


def test_the_evaluation_report_page_links_every_episode_and_sorts(browser, tmp_path):
    out = tmp_path / "eval"
    assert cli.main(["eval", "--episodes", "3", "--mllm", "oracle", "--no-progress",
                     "--out", str(out)]) == 0  # fmt: skip
    page = browser.new_page()
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto((out / "report.html").as_uri())
    assert errors == []
    assert page.locator("#episodes tbody tr").count() == 3
    assert page.locator("svg").count() == 5  # matplotlib's figures, inline
    links = page.eval_on_selector_all("#episodes a", "as => as.map(a => a.href)")
    assert len(links) == 3
    ne = "Array.from(document.querySelectorAll('#episodes tbody tr')).map(r => parseFloat(r.cells[3].dataset.v))"
    page.click("#episodes th:nth-child(4)")
    ascending = page.evaluate(ne)
    assert ascending == sorted(ascending)
    page.click("#episodes th:nth-child(4)")
    assert page.evaluate(ne) == sorted(ascending, reverse=True)
    page.check("#errors-only")  # no errors in this run: every row is hidden
    assert page.locator("#episodes tbody tr:visible").count() == 0
    page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
    for link in links:
        episode = browser.new_page()
        episode.goto(link)
        assert episode.locator("section.step").count() > 0
        assert episode.locator("img.map").count() == 1  # the scene eval wrote beside the trace
        widths = episode.eval_on_selector_all("img", "imgs => imgs.map(i => i.naturalWidth)")
        assert all(w > 0 for w in widths)
        episode.close()
    page.close()
