"""Files from elsewhere are hostile: a trace whose images point anywhere (absolute paths,
``../``, symlinks out of its folder, /dev/zero, a FIFO, a huge file), and map files made to
exhaust memory or break the drawing. Each must end in a note on the page or a TraceError
naming the file, in bounded time and memory."""

from __future__ import annotations

import html
import io
import json
import os
import shutil
import threading
import zipfile

import numpy as np
import pytest

from fastsmartway import TraceError, cli
from fastsmartway.records import read_trace
from fastsmartway.topdown import EpisodeMap, TopDownView, read_episode_map, write_episode_map
from fastsmartway.view import MAX_IMAGE_BYTES, episode_page


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert cli.main(["demo", "--seed", "3", "--out", str(out)]) == 0
    return out


def _retargeted(demo, tmp_path, target: str):
    """A copy of the demo's trace whose first image is ``target``."""
    folder = tmp_path / "t"
    shutil.copytree(demo, folder)
    lines = (folder / "trace.jsonl").read_text().splitlines()
    for k, line in enumerate(lines):
        data = json.loads(line)
        if (data.get("record") or {}).get("images"):
            data["record"]["images"][0]["path"] = target
            lines[k] = json.dumps(data)
            break
    (folder / "trace.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def _page(folder, seconds=20.0):
    """The page of ``folder/trace.jsonl``, made in a thread that must finish in time."""
    done: list[str] = []
    worker = threading.Thread(
        target=lambda: done.append(episode_page(read_trace(folder / "trace.jsonl"),
                                                folder / "trace.jsonl")), daemon=True,
    )  # fmt: skip
    worker.start()
    worker.join(seconds)
    assert not worker.is_alive(), "the page hung"
    return html.unescape(done[0])


@pytest.mark.parametrize(("target", "said"), [
    ("/etc/hostname", "is not a file of the trace's images folder"),
    ("../../../../etc/passwd", "is not a file of the trace's images folder"),
    ("trace.images/../trace.jsonl", "is not a file of the trace's images folder"),
    ("/dev/zero", "is not a file of the trace's images folder"),
    ("other.images/step-000-01.jpg", "is not a file of the trace's images folder"),
])  # fmt: skip
def test_images_outside_the_traces_folder_are_never_read(demo, tmp_path, target, said):
    page = _page(_retargeted(demo, tmp_path, target))
    assert said in page
    assert "missing" not in page.split(said)[0][-200:]  # nothing tells whether the file exists


def test_a_symlink_out_of_the_images_folder_is_refused(demo, tmp_path):
    folder = _retargeted(demo, tmp_path, "trace.images/step-000-01.jpg")
    image = folder / "trace.images" / "step-000-01.jpg"
    secret = tmp_path / "secret.jpg"
    shutil.copy(image, secret)  # the same bytes: the hash would match
    image.unlink()
    image.symlink_to(secret)
    assert "leads outside the trace's images folder" in _page(folder)


def test_a_fifo_a_device_and_a_huge_file_in_the_folder_are_notes(demo, tmp_path):
    folder = _retargeted(demo, tmp_path, "trace.images/step-000-01.jpg")
    images = folder / "trace.images"
    (images / "step-000-01.jpg").unlink()
    os.mkfifo(images / "step-000-01.jpg")  # nobody writes: reading it would block forever
    assert "is not a regular file" in _page(folder)
    (images / "step-000-01.jpg").unlink()
    (images / "step-000-01.jpg").symlink_to("/dev/zero")
    assert "leads outside the trace's images folder" in _page(folder)
    (images / "step-000-01.jpg").unlink()
    with open(images / "step-000-01.jpg", "wb") as file:
        file.truncate(MAX_IMAGE_BYTES + 1)  # sparse: no disk used
    assert "over the" in _page(folder)


def test_the_images_of_the_trace_itself_still_show(demo, tmp_path):
    page = _page(_retargeted(demo, tmp_path, "trace.images/step-000-01.jpg"))
    assert page.count("data:image/jpeg;base64,") > 10
    assert "not a file of the trace" not in page


# -- hostile map files ---------------------------------------------------------------------


def _good_map():
    grid = np.ones((20, 30), dtype=bool)
    path = ((1.0, 0.0, 2.0), (1.2, 0.0, 2.1))
    return EpisodeMap("7", "s", path[0], (3.0, 0.0, -1.0), 3.0, path, path,
                      TopDownView(grid, -1.5, 2.5, 0.05, 0.1), step_ends=(0, 1))  # fmt: skip


def _archive(path, members: dict[str, bytes | np.ndarray]):
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, value in members.items():
            if isinstance(value, np.ndarray):
                buffer = io.BytesIO()
                np.lib.format.write_array(buffer, value, allow_pickle=False)
                value = buffer.getvalue()
            archive.writestr(name, value)


def _members(**changes):
    good = io.BytesIO()
    write_episode_map(good, _good_map())
    with zipfile.ZipFile(io.BytesIO(good.getvalue())) as archive:
        members: dict[str, bytes | np.ndarray] = {n: archive.read(n) for n in archive.namelist()}
    meta = json.loads(str(np.lib.format.read_array(io.BytesIO(members["meta.npy"]))))
    for key, value in changes.items():
        if key.startswith("meta_"):
            meta[key[5:]] = value
        elif value is None:
            members.pop(f"{key}.npy")
        else:
            members[f"{key}.npy"] = value
    members["meta.npy"] = changes.get("meta", np.asarray(json.dumps(meta)))
    return members


def test_a_grid_that_inflates_to_a_gibibyte_is_refused_before_decompression(tmp_path):
    """A 1 MB file whose grid inflates to 1 GiB (and an unused member beside it): refused from
    the sizes in the archive's directory, fast, without allocating it (60 s and 2.2 GB before)."""
    import resource
    import time

    target = tmp_path / "bomb.map.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "|b1", "fortran_order": False,
                                                  "shape": (32768, 32768)})  # fmt: skip
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in ("navigable.npy", "unused.npy"):
            with archive.open(name, "w", force_zip64=True) as member:
                member.write(header.getvalue())
                chunk = bytes(1 << 20)
                for _ in range(1024):
                    member.write(chunk)
    assert target.stat().st_size < 4 * 1024 * 1024
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.monotonic()
    with pytest.raises(TraceError, match=r"bomb\.map\.npz: .*(unexpected members|decompressed)"):
        read_episode_map(target)
    assert time.monotonic() - start < 5
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200 * 1024  # KiB


@pytest.mark.parametrize(("changes", "said"), [
    ({"path": np.asarray([[1e9, 0.0, 0.0]])}, "path: expected finite coordinates"),
    ({"meta_goal_radius": 1e4}, "meta.goal_radius: expected a number in"),
    ({"meta_meters_per_pixel": 5e-324}, "meta.meters_per_pixel"),
    ({"meta_meters_per_pixel": 1e300}, "meta.meters_per_pixel"),
    ({"meta_lower_x": float("nan")}, "meta.lower_x"),
    ({"meta": np.asarray("[1, 2]")}, "meta: expected a JSON object"),
    ({"navigable": np.zeros((3, 3), dtype=np.float64)}, "navigable: expected 2-D of kind 'b'"),
    ({"start": np.zeros(4)}, "start: expected 1-D"),
    ({"path": np.zeros((2, 3), dtype=np.complex128)}, "path: expected 2-D of kind 'fiu'"),
    ({"reference": None}, "no 'reference' member"),
])  # fmt: skip
def test_bad_shapes_dtypes_and_numbers_are_trace_errors_naming_the_file(tmp_path, changes, said):
    target = tmp_path / "bad.map.npz"
    _archive(target, _members(**changes))
    with pytest.raises(TraceError) as caught:
        read_episode_map(target)
    assert str(target) in str(caught.value)
    assert said in str(caught.value)


def test_a_bad_map_beside_a_trace_is_a_note_on_the_page(demo, tmp_path):
    folder = _retargeted(demo, tmp_path, "trace.images/step-000-01.jpg")
    _archive(folder / "trace.map.npz", _members(meta_goal_radius=1e4))
    page = _page(folder)
    assert "The map file:" in page
    assert "meta.goal_radius" in page


def test_a_far_point_draws_a_bounded_canvas(tmp_path):
    """A point 9 km away (within the numbers accepted): the picture is at most 4096 pixels of
    world on a side, not 720,000."""
    from PIL import Image

    from fastsmartway.sim.maps import MAX_CANVAS_PX, draw_episode_map

    far = EpisodeMap("7", "s", (0.0, 0.0, 0.0), (9000.0, 0.0, 0.0), 3.0,
                     ((0.0, 0.0, 0.0),), ((0.0, 0.0, 0.0), (9000.0, 0.0, 0.0)))  # fmt: skip
    out = io.BytesIO()
    draw_episode_map(far, out)
    width, height = Image.open(io.BytesIO(out.getvalue())).size
    assert max(width, height) <= MAX_CANVAS_PX + 200
