"""Seconds per step around the model: tags beside the decision, perception beside the stream, the
Stretch's frontal capture, and what a run costs (docs/latency.md).

Run with ``nox -s bench`` (or ``python benchmarks/bench_step.py``; the estimate needs
``fastsmartway[tokens]``). Each figure is printed beside its baseline measured in the same run:

1. Tags beside the decision: a loopback server (127.0.0.1) answering a decision after 3 s and a
   tagging request after 2 s; the same episode with the tagger inline (tag, then decide) and
   beside the decision call.
2. Perception beside the stream: the loopback SSE server of ``bench_latency.py`` (0.6 s to the
   first token, 70 tokens/s, a paper-length reply), a robot whose motion takes ``--motion`` s and
   a camera whose capture takes 1 s; with and without the look-ahead.
3. The Stretch's frontal capture: the capture plan's time for the three frontal views at
   stretch_body's default head profile, measured against a head stand-in that pans in time
   (1 ms integration) and a 15 fps camera, in the planned order and left to right.
4. ``eval --estimate``'s table for 100 R2R-CE-length episodes with GPT-4o, both orders.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler
from pathlib import Path

import fastsmartway as fsw
from fastsmartway.testing import RecordingRobot, make_view

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
import bench_latency as bl  # noqa: E402


class DelayedServer(bl.Loopback):
    """Chat Completions on 127.0.0.1: a tagging request answered after ``tag_s``, a decision
    after ``decide_s``, from the scripted decisions in order."""

    def __init__(self, decisions: list[str], decide_s: float, tag_s: float) -> None:
        self.decisions = list(decisions)
        lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:
                pass

            def do_POST(self) -> None:
                body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
                schema = (body.get("response_format") or {}).get("json_schema") or {}
                if schema.get("name") == "object_tags":
                    n = len(schema["schema"]["properties"])
                    time.sleep(tag_s)
                    text = json.dumps({f"Image {i}": ["door", "sofa"] for i in range(1, n + 1)})
                else:
                    time.sleep(decide_s)
                    with lock:
                        text = server.decisions.pop(0)
                payload = json.dumps({"model": "bench", "choices": [{"index": 0, "message": {
                    "role": "assistant", "content": text}, "finish_reason": "stop"}],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}})  # fmt: skip
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload.encode())

        self._serve(Handler)


class Views:
    """Twelve or three views, each capture taking ``capture_s``."""

    def __init__(self, capture_s: float = 0.0) -> None:
        self.capture_s = capture_s
        self.views = {12: [make_view(30.0 * i, 6.0) for i in range(12)],
                      3: [make_view(y, 6.0) for y in (30.0, 0.0, -30.0)]}  # fmt: skip

    def observe(self, yaws: list[float]) -> list[fsw.View]:
        time.sleep(self.capture_s)
        return self.views[len(yaws)]


def _decisions(steps: int) -> list[str]:
    return [json.dumps(bl.INITIAL)] + [json.dumps(bl.PAPER_STEP)] * steps + [json.dumps(bl.STOP)]


def tags_beside(steps: int) -> None:
    print("1. Tags beside the decision (decision 3 s, tagging 2 s, loopback server):\n")
    print("| tagging | decisions | episode wall | per decision |")
    print("|---|---|---|---|")
    for mode in ("inline", "beside"):
        server = DelayedServer(_decisions(steps), decide_s=3.0, tag_s=2.0)
        try:
            with fsw.OpenAIChat("bench", base_url=server.url) as chat:
                config = fsw.AgentConfig(obstacle_memory_steps=0)
                nav = fsw.Navigator(chat, Views(), RecordingRobot(), config=config,
                                    tagger=fsw.MLLMTagger(chat), tagging=mode)  # fmt: skip
                start = time.perf_counter()
                result = nav.run("Walk down the hallway and stop by the refrigerator.")
                wall = time.perf_counter() - start
                nav.close()
        finally:
            server.close()
        n = len(result.records)
        print(f"| {mode} | {n} | {wall:.2f} s | {wall / n:.2f} s |")
    print()


class TimedRobot(RecordingRobot):
    def __init__(self, motion_s: float) -> None:
        super().__init__()
        self.motion_s = motion_s

    def execute(self, command: fsw.Command) -> fsw.MotionResult:
        if isinstance(command, fsw.Move):
            time.sleep(self.motion_s)
        return super().execute(command)


def perception_beside(steps: int, motion_s: float) -> None:
    print(f"2. Perception beside the stream (0.6 s to first token, 70 tokens/s, motion "
          f"{motion_s:g} s, capture 1 s):\n")  # fmt: skip
    print("| look-ahead | decisions | episode wall | per decision | perception hidden |")
    print("|---|---|---|---|---|")
    walls = {}
    for ahead in (False, True):
        server = bl.Server(_decisions(steps), 0.6, 70.0)
        try:
            with fsw.OpenAIChat("bench", base_url=server.url, stream=True) as chat:
                config = fsw.AgentConfig(obstacle_memory_steps=0)
                nav = fsw.Navigator(chat, Views(1.0), TimedRobot(motion_s), config=config,
                                    look_ahead=ahead)  # fmt: skip
                start = time.perf_counter()
                result = nav.run("Walk down the hallway and stop by the refrigerator.")
                walls[ahead] = time.perf_counter() - start
                nav.close()
        finally:
            server.close()
        n = len(result.records)
        looked = sum(1 for r in result.records if any("during its stream" in x for x in r.notes))
        hidden = (
            ""
            if not ahead
            else f"{(walls[False] - walls[True]) / max(1, looked):.2f} s of 1 s, {looked} steps"
        )
        print(
            f"| {'on' if ahead else 'off'} | {n} | {walls[ahead]:.2f} s | {walls[ahead] / n:.2f} s | {hidden} |"
        )
    print()


def stretch_capture() -> None:
    import test_stretch_faults as sf
    from fastsmartway.robots.stretch import StretchRobot

    print("3. The Stretch's frontal capture (head_pan 3.0 rad/s, 8.0 rad/s^2; 15 fps):\n")
    clock = sf.Clock()
    body = sf.Body(sf.TimedBase(clock))
    body.head = sf.TimedHead(clock)

    def camera(yaw_deg: float) -> fsw.View:
        clock.sleep((math.floor(clock() * 15.0) + 1) / 15.0 - clock())
        return make_view(yaw_deg, 3.0)

    robot = StretchRobot(body, camera, clock=clock, sleep=clock.sleep, frame_rate_hz=15.0)
    order, predicted = robot.capture_plan([30.0, 0.0, -30.0])
    rows = []
    for name, plan in (("planned", None), ("left to right", ([0, 1, 2], 0.0))):
        if plan is not None:
            robot.capture_plan = lambda pans, plan=plan: plan  # type: ignore[method-assign]
        start = clock()
        robot.observe([30.0, 0.0, -30.0])
        rows.append((name, clock() - start))
    print("| order | head moves | measured (stand-in) |")
    print("|---|---|---|")
    yaws = [30.0, 0.0, -30.0]
    for (name, seconds), visits in zip(rows, ([yaws[i] for i in order], yaws), strict=True):
        print(f"| {name} | 0 -> {' -> '.join(f'{v:g}' for v in visits)} -> 0 | {seconds:.2f} s |")
    print(f"\nModel (capture_plan, with 0.1 s settling per view): {predicted:.2f} s per frontal "
          "step; the paper's Table I: perception 5.13 s per step.\n")  # fmt: skip


def estimate() -> None:
    from fastsmartway.eval.costs import PRICES
    from fastsmartway.eval.estimate import estimate_run, length_scale, table
    from fastsmartway.eval.r2r import load_r2r_ce

    scale = length_scale(load_r2r_ce(HERE.parent / "tests" / "data" / "r2r_ce_opennav100.json.gz"))
    config = fsw.AgentConfig(fpbr_prediction=False, motion_profile="paper")  # r2r-ce defaults
    print("4. What the paper's 100 episodes cost with GPT-4o (eval --estimate, r2r-ce defaults, "
          "the MLLM tagging):\n")  # fmt: skip
    for order in ("paper", "cache_friendly"):
        print(f"Order {order}:")
        print(table(estimate_run(PRICES["gpt-4o"], episodes=100, order=order, mllm_tagger=True,
                                 length_scale=scale, config=config), "gpt-4o"))  # fmt: skip
        print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3, help="frontal steps before the stop")
    parser.add_argument("--motion", type=float, default=2.0, help="seconds a motion takes")
    args = parser.parse_args()
    fsw.warmup(simulator=False)
    tags_beside(args.steps)
    for motion in sorted({args.motion, 0.5}, reverse=True):
        perception_beside(args.steps, motion)
    stretch_capture()
    estimate()


if __name__ == "__main__":
    main()
