"""The episode page in a real browser: Debian's Chromium, headless, driven by playwright from
``file://`` (docs/viewer.md). Skipped only where Chromium cannot run; ``.ci/run`` installs it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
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
    from fastsmartway.topdown import read_episode_map

    trace = read_trace(demo / "trace.jsonl")
    episode_map = read_episode_map(demo / "trace.map.npz")  # the episode and its dense path
    assert len(episode_map.step_ends) == len(trace.records)
    assert episode_map.view is None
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
    moved inside the map area rather than cut."""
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
    labels = maps.Labeller(draw, (0, 0, 100, 40))
    assert labels.add((98.0, 20.0), "refrigerator", font=maps.font(11), fill="black")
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


def _watched(browser):
    """A new page and the list its console errors and uncaught exceptions go to."""
    page, errors = browser.new_page(), []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return page, errors


def test_a_habitat_evaluation_has_top_down_maps_in_chromium(browser, tmp_path):
    """eval --dataset r2r-ce (the stand-in habitat behind the bridge): each traced episode's map
    file holds habitat's top-down view, and its page shows it, whole and per step."""
    import sys

    from fastsmartway.episode import habitat_to_world
    from fastsmartway.records import read_trace
    from fastsmartway.topdown import read_episode_map
    from test_habitat import STANDIN, r2r_episodes, write_r2r

    for seed in (5, 6):
        folder = tmp_path / "scene_datasets" / "mp3d" / f"proc-{seed}"
        folder.mkdir(parents=True)
        (folder / f"proc-{seed}.glb").write_bytes(b"glTF")
        (folder / f"proc-{seed}.navmesh").write_bytes(b"navmesh")
    episodes_file, gt_file = write_r2r(tmp_path, r2r_episodes((5, 6)))
    out = tmp_path / "out"
    assert cli.main(["eval", "--dataset", "r2r-ce", "--episodes-file", str(episodes_file),
                     "--gt-file", str(gt_file), "--mllm", "random", "--no-progress",
                     "--scenes", str(tmp_path / "scene_datasets"), "--habitat-python",
                     sys.executable, "--habitat-backend", STANDIN, "--out", str(out)]) == 0  # fmt: skip
    pages = sorted((out / "traces").glob("*.html"))
    assert len(pages) == 2
    for page_path in pages:
        episode_map = read_episode_map(page_path.with_suffix(".map.npz"))
        assert episode_map.view is not None
        assert episode_map.view.navigable.mean() > 0.2
        records = read_trace(page_path.with_suffix(".jsonl")).records
        steps = len(records)
        assert len(episode_map.step_ends) == steps  # each step's end, found in the dense path
        for record in records:  # the dense path so far ends where the robot reported it was
            end = habitat_to_world(episode_map.path_after(record.index)[-1])
            assert end[:2] == pytest.approx((record.pose.x, record.pose.y), abs=1e-6)
        page, errors = _watched(browser)
        page.goto(page_path.as_uri())
        assert errors == []
        assert page.locator("img.map").count() == 1
        assert page.locator("section.step img.map-step").count() == steps
        widths = page.eval_on_selector_all(
            "img", "imgs => imgs.map(i => i.complete && i.naturalWidth)"
        )
        assert all(w > 0 for w in widths)
        assert "No top-down map" not in page.content()
        page.screenshot(path=str(tmp_path / f"{page_path.stem}.png"), full_page=True)
        page.close()


def test_the_habitat_map_shows_the_navigable_area_under_the_paths(tmp_path):
    """Around the episode: the navmesh's floor (light) and the rest (grey), the paths over it,
    the legend wrapped inside the picture's width."""
    from PIL import Image

    from fastsmartway.episode import world_to_habitat
    from fastsmartway.sim import maps
    from fastsmartway.topdown import EpisodeMap, TopDownView

    # a 4 m x 4 m room of floor, habitat x, z in [0, 4): samples every 0.1 m
    grid = np.zeros((40, 40), dtype=bool)
    grid[5:35, 5:35] = True
    view = TopDownView(grid, 0.0, 0.0, 0.1, 0.0)
    start, goal = world_to_habitat((-1.0, -1.0, 0.0)), world_to_habitat((-3.0, -3.0, 0.0))
    episode_map = EpisodeMap("1", "mp3d/a/a.glb", start, goal, 0.5, (start, goal),
                             (start, world_to_habitat((-2.0, -1.0, 0.0))), view)  # fmt: skip
    maps.draw_episode_map(episode_map, tmp_path / "map.png", title="Episode 1", margin_m=1.0)
    with Image.open(tmp_path / "map.png") as image:
        rgb = image.convert("RGB")
        scale = 40  # px per metre

        def at(wx, wy):  # world X from -4.5, Y up to 0, 1 m beyond the goal's circle; 0.5 m margin
            return rgb.getpixel((int((wx + 4.5 + 0.5) * scale), int(28 + (0.0 + 0.5 - wy) * scale)))

        assert at(-1.5, -3.0) == maps.NAVIGABLE  # inside the room, away from the paths
        assert at(-0.2, -0.2) == maps.OUTSIDE  # habitat x, z < 0.5: outside it
        assert at(-4.2, -1.0) == maps.OUTSIDE  # habitat z > 3.5
        assert rgb.getpixel((2, rgb.height - 2)) == (245, 245, 245)  # the legend band
    narrow = maps._legend_layout(maps.LEGEND, 160, maps.font(11))
    assert max(row for _, row, _ in narrow) >= 2  # wrapped onto several rows
    assert all(x + 22 + maps.font(11).getlength(item[2]) <= 160 for x, _, item in narrow)


def test_a_map_file_reads_back_and_a_foreign_one_is_refused(tmp_path):
    from fastsmartway import InvalidInputError, TraceError
    from fastsmartway.topdown import EpisodeMap, TopDownView, read_episode_map, write_episode_map

    grid = np.random.default_rng(0).random((7, 9)) > 0.5
    path = ((1.0, 0.0, 2.0), (1.2, 0.0, 2.1), (1.4, 0.0, 2.2), (1.4, 0.0, 2.2))
    original = EpisodeMap("42", "mp3d/s/s.glb", (1.0, 0.0, 2.0), (3.0, 0.0, -1.0), 3.0,
                          ((1.0, 0.0, 2.0), (3.0, 0.0, -1.0)), path,
                          TopDownView(grid, -1.5, 2.5, 0.05, 0.12), step_ends=(2, 2, 3))  # fmt: skip
    write_episode_map(tmp_path / "a.map.npz", original)
    back = read_episode_map(tmp_path / "a.map.npz")
    np.testing.assert_array_equal(back.view.navigable, grid)
    assert (back.view.lower_x, back.view.lower_z, back.view.meters_per_pixel, back.view.height) == (
        -1.5, 2.5, 0.05, 0.12)  # fmt: skip
    assert (back.episode_id, back.scene_id, back.goal_radius) == ("42", "mp3d/s/s.glb", 3.0)
    assert back.path == original.path
    assert back.reference_path == original.reference_path
    assert back.step_ends == (2, 2, 3)
    assert back.path_after(0) == path[:3]
    assert back.path_after(3) is None  # a step the map does not know
    with pytest.raises(InvalidInputError, match="step_ends"):
        EpisodeMap("1", "s", path[0], path[1], 3.0, (), path, step_ends=(2, 1))
    with pytest.raises(InvalidInputError, match="step_ends"):
        EpisodeMap("1", "s", path[0], path[1], 3.0, (), path, step_ends=(4,))
    np.savez(tmp_path / "other.npz", meta=np.asarray('{"format": "something/9"}'))
    with pytest.raises(TraceError, match=r"not a fastsmartway-map/1 map file.*something/9"):
        read_episode_map(tmp_path / "other.npz")
    (tmp_path / "junk.map.npz").write_bytes(b"not a zip")
    with pytest.raises(TraceError, match=r"junk\.map\.npz.*expected a numpy \.npz archive"):
        read_episode_map(tmp_path / "junk.map.npz")


def test_a_trace_that_cannot_be_drawn_is_listed_on_the_report_page(tmp_path):
    """Its row has no link, and the page says which trace got no page and why."""
    from fastsmartway import AgentConfig, sim
    from fastsmartway.eval import evaluate
    from fastsmartway.factory import NavigatorFactory
    from fastsmartway.report_page import write_report_pages

    report = evaluate(sim.procedural_episodes(2, 4), sim.ProceduralEnvironment,
                      NavigatorFactory("oracle", AgentConfig(), {}), workers=1, progress=False,
                      trace_dir=tmp_path / "traces")  # fmt: skip
    broken = report.rows[1].trace
    (tmp_path / broken).write_text('{"type": "step"}\n')  # no header: not a trace
    text = write_report_pages(report, tmp_path).read_text()
    assert "No page for these traces" in text
    assert f"<li>{broken}: TraceError" in text
    assert text.count('<a href="traces/') == 1


def _doc_metrics():
    """docs/evaluation.md's "Metrics" table: label -> definition."""
    text = (Path(__file__).resolve().parent.parent / "docs" / "evaluation.md").read_text()
    table = text.split("## Metrics", 1)[1].split("\n\n", 2)[1]
    rows = [line.split(" | ", 1) for line in table.splitlines()[2:]]
    return {label.strip("| "): definition.rstrip(" |") for label, definition in rows}


def test_the_report_legend_is_the_docs_metrics_table_word_for_word():
    from fastsmartway.eval.report import LABELS, LEGEND

    doc = _doc_metrics()
    assert {LABELS[name].removesuffix(" (m)"): text for name, text in LEGEND.items()} == doc


def test_the_report_page_speaks_the_reports_language_in_chromium(browser, tmp_path):
    """report.html in Chromium: the metrics under report.md's names and scale (x100 but NE and
    TL), each linked to its legend entry, the opening sentences (rule, motion profile, runs
    note), the settings, and a tokens plot that says there are none."""
    import json

    out = tmp_path / "eval"
    assert cli.main(["eval", "--episodes", "3", "--mllm", "follower", "--no-progress",
                     "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "report.json").read_text())
    page, errors = _watched(browser)
    page.goto((out / "report.html").as_uri())
    assert errors == []
    names = page.eval_on_selector_all("#metrics th a", "as => as.map(a => a.textContent)")
    assert names == ["SR", "SPL", "nDTW", "SDTW", "OSR", "NE (m)", "TL (m)"]
    cells = page.eval_on_selector_all("#metrics tr td", "ts => ts.map(t => t.textContent)")
    keys = ["success", "spl", "ndtw", "sdtw", "oracle_success", "navigation_error", "path_length"]
    for key, cell in zip(keys, cells, strict=True):
        agg = report["aggregate"][key]
        k = 1.0 if key in ("navigation_error", "path_length") else 100.0
        lo, hi = agg["ci95"]
        assert cell == f"{agg['mean'] * k:.2f} [{lo * k:.2f}, {hi * k:.2f}]"
    for anchor in page.eval_on_selector_all("#metrics th a", "as => as.map(a => a.hash)"):
        entry = page.locator(anchor)
        assert entry.count() == 1
        assert entry.is_visible()
    assert "SR * nDTW" in page.locator("#legend").inner_text()
    summary = page.locator("#summary").inner_text()
    assert "success (vlnce): NE < 3 m and stop called" in summary
    assert "motion profile: safe" in summary
    assert "Averaged over 1 run(s): the paper reports the mean of four runs" in summary
    settings = page.locator("#settings").inner_text()
    assert "config.motion_profile" in settings
    assert '"follower"' in settings
    assert "motion_profile: safe clamps every forward motion" in page.locator("main").inner_text()
    tokens = page.locator(".figure", has=page.locator("text", has_text="Tokens per episode"))
    assert tokens.locator("text", has_text="no tokens").count() == 1
    sr = page.eval_on_selector_all(
        "#episodes tbody tr", "rs => rs.map(r => r.cells[2].textContent)"
    )
    assert set(sr) <= {"0.00", "100.00"}  # x100 as report.md prints it
    page.close()
