"""Latency per step with a streaming MLLM: time to action against time to complete, and tokens.

Run with ``nox -s bench`` (or ``python benchmarks/bench_latency.py`` with ``fastsmartway[tokens]``
installed). A loopback server (127.0.0.1) streams a recorded-length reply as server-sent events,
one o200k token per event, after a first-token delay (defaults: 0.6 s, 70 tokens/s, as GPT-4o);
the robot's motion takes time (60 deg/s turning, 0.5 m/s driving). The same episode runs with
early action (the navigator moves once the reply's action keys are whole) and without (it waits
for the whole reply). Then: the prompt prefix every step of an episode shares (what a prefix
cache reuses) per phase and order, and the input and output tokens per step of the paper and
lean profiles.

The replies are example replies written to each profile's instructions (a paper-length one of
about 300 tokens, and its lean counterpart), not model outputs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import fastsmartway as fsw
from fastsmartway.testing import FixedSensor, RecordingRobot, make_view
from fastsmartway.tokens import count_prompt_tokens, count_text_tokens, shared_prefix_tokens

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import prompt_fixtures as fx

PROGRESS = [
    {"Subgoal": "Leave the bedroom through the door on the left", "Status": "Completed"},
    {
        "Subgoal": "Walk down the hallway past the framed pictures on the wall",
        "Status": "In Progress",
    },
    {"Subgoal": "Turn right into the kitchen at the end of the hallway", "Status": "Not Started"},
    {"Subgoal": "Stop next to the refrigerator beside the pantry door", "Status": "Not Started"},
]
PAPER_STEP = {
    "Thought": (
        "The instruction asks me to walk down the hallway past the framed pictures and then turn "
        "right into the kitchen. Image 2 shows the hallway straight ahead with two framed pictures "
        "on the left wall, and the path is clear for 3.4 meters. Image 3 shows a closed door on "
        "the right, not the kitchen entrance. My previous prediction matches what I see, so the "
        "last action was right; I keep going forward, slightly left to stay centred."
    ),
    "Prediction": (
        "After moving forward I expect to pass the framed pictures and to see the end of the "
        "hallway with an opening on the right leading into a kitchen with white cabinets."
    ),
    "Selected Image": 2,
    "Action Option": "B",
    "Degree": 10,
    "Safe Distance": 2.0,
    "Confuse": False,
    "Updated History": {
        "Trajectory Summary": (
            "Left the bedroom through the door on the left; walking down the hallway "
            "toward the kitchen."
        ),
        "Instruction Progress": PROGRESS,
    },
}
LEAN_STEP = {
    "Thought": (
        "Image 2 shows the hallway with the framed pictures, clear for 3.4 meters; the kitchen "
        "should open on the right at its end."
    ),
    "Prediction": "The end of the hallway with the kitchen opening on the right.",
    "Selected Image": 2,
    "Action Option": "B",
    "Degree": 10,
    "Safe Distance": 2.0,
    "Confuse": False,
    "Updated History": {
        "Trajectory Summary": "Left the bedroom; walking down the hallway toward the kitchen.",
        "Instruction Progress": [PROGRESS[1]],
    },
}
INITIAL = {
    "Thought": "Image 3 shows the bedroom door on the left, clear for 2.5 meters.",
    "Selected Image": 3,
    "Safe Distance": 1.0,
    "Trajectory Summary": "Standing in a bedroom; the door is to the left.",
    "Instruction Progress": PROGRESS,
}
STOP = {**PAPER_STEP, "Action Option": "E", "Degree": None, "Safe Distance": 0.0}


def _tokens(text: str) -> list[str]:
    from fastsmartway.tokens import _encoding

    encoding = _encoding()
    return [encoding.decode([t]) for t in encoding.encode_ordinary(text)]


class Loopback:
    """A ThreadingHTTPServer on 127.0.0.1 (an ephemeral port) serving ``handler``."""

    def _serve(self, handler: type[BaseHTTPRequestHandler]) -> None:
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


class Server(Loopback):
    """Streams each scripted reply as SSE, one token an event."""

    def __init__(self, replies: list[str], ttft_s: float, rate: float) -> None:
        self.replies = list(replies)
        lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: object) -> None:
                pass

            def do_POST(self) -> None:
                self.rfile.read(int(self.headers.get("Content-Length", 0)))
                with lock:
                    text = server.replies.pop(0)
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                time.sleep(ttft_s)
                for token in _tokens(text):
                    event = {"choices": [{"index": 0, "delta": {"content": token}}]}
                    self.wfile.write(f"data: {json.dumps(event)}\n\n".encode())
                    self.wfile.flush()
                    time.sleep(1.0 / rate)
                done = {"choices": [{"index": 0, "delta": {}, "finish_reason": "stop"}]}
                self.wfile.write(f"data: {json.dumps(done)}\n\ndata: [DONE]\n\n".encode())
                self.wfile.flush()

        self._serve(Handler)


class TimedRobot(RecordingRobot):
    """A base whose motion takes time: 60 deg/s turning, 0.5 m/s driving."""

    def execute(self, command: fsw.Command) -> fsw.MotionResult:
        if isinstance(command, fsw.Move):
            time.sleep(abs(command.turn_deg) / 60.0 + command.forward_m / 0.5)
        return super().execute(command)


def episode(early: bool, steps: int, ttft_s: float, rate: float) -> tuple[float, list]:
    replies = [json.dumps(INITIAL)] + [json.dumps(PAPER_STEP)] * steps + [json.dumps(STOP)]
    server = Server(replies, ttft_s, rate)
    try:
        client = fsw.OpenAIChat("bench", base_url=server.url, stream=True)
        sensor = FixedSensor([make_view(y, 6.0) for y in (30.0, 0.0, -30.0)])
        config = fsw.AgentConfig(obstacle_memory_steps=0)
        nav = fsw.Navigator(client, sensor, TimedRobot(), config=config, early_action=early)
        start = time.perf_counter()
        result = nav.run("Leave the bedroom, walk down the hallway and stop by the refrigerator.")
        wall = time.perf_counter() - start
        client.close()
    finally:
        server.close()
    return wall, result.records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ttft", type=float, default=0.6, help="seconds to the first token")
    parser.add_argument("--rate", type=float, default=70.0, help="tokens per second")
    parser.add_argument("--steps", type=int, default=2, help="frontal steps before the stop")
    args = parser.parse_args()
    fsw.warmup(simulator=False)
    reply_tokens = count_text_tokens(json.dumps(PAPER_STEP))
    history = count_text_tokens(json.dumps({"Updated History": PAPER_STEP["Updated History"]}))
    print(f"Paper-length step reply: {reply_tokens} tokens, {history} of them the Updated History; "
          f"first token after {args.ttft:g} s, {args.rate:g} tokens/s.\n")  # fmt: skip
    early_wall, early_records = episode(True, args.steps, args.ttft, args.rate)
    late_wall, _ = episode(False, args.steps, args.ttft, args.rate)
    rows = [r for r in early_records if r.phase == "step" and r.stream and r.stream.action_s]
    print("| frontal step | first token | time to action | time to complete | action / complete |")
    print("|---|---|---|---|---|")
    ratios = []
    for r in rows:
        s = r.stream
        ratios.append(s.action_s / s.complete_s)
        print(f"| {r.index} | {s.first_token_s:.2f} s | {s.action_s:.2f} s | {s.complete_s:.2f} s | "
              f"{s.action_s / s.complete_s:.0%} |")  # fmt: skip
    print(f"\nMedian time to action / time to complete: {statistics.median(ratios):.0%} "
          "(target at most 65%).")  # fmt: skip
    print(f"Episode wall time ({len(early_records)} steps): {early_wall:.1f} s with early action, "
          f"{late_wall:.1f} s waiting for whole replies ({early_wall / late_wall:.0%}).\n")  # fmt: skip

    # the prefix every prompt of a phase shares within an episode
    base = fx.step_context(**fx.ABLATIONS["both"])
    later = dataclasses.replace(base, step_index=base.step_index + 4,
                                previous_thought="Another thought.", observation=fx.frontal_observation())  # fmt: skip
    print("| phase | order | shared prompt prefix (tokens) | prompt tokens (one step) |")
    print("|---|---|---|---|")
    for order in ("paper", "cache_friendly"):
        library = fsw.PromptLibrary(order=order)
        pair = [library.render_step(base), library.render_step(later)]
        print(
            f"| step | {order} | {shared_prefix_tokens(pair)} | {count_prompt_tokens(pair[0]).total} |"
        )
    initial = fsw.PromptLibrary()
    first = initial.render_initial(fx.initial_context(True, True))
    print(f"| initial | (both) | {shared_prefix_tokens([first, _other_panorama(initial)])} | "
          f"{count_prompt_tokens(first).total} |")  # fmt: skip
    print()
    print("| profile | input tokens per step | reply tokens per step |")
    print("|---|---|---|")
    for profile, reply in (("paper", PAPER_STEP), ("lean", LEAN_STEP)):
        prompt = fsw.PromptLibrary().render_step(dataclasses.replace(base, profile=profile))
        print(f"| {profile} | {count_prompt_tokens(prompt).total} | "
              f"{count_text_tokens(json.dumps(reply))} |")  # fmt: skip


def _other_panorama(library: fsw.PromptLibrary) -> fsw.Prompt:
    context = fx.initial_context(True, True)
    observation = dataclasses.replace(context.observation, sentences=tuple(
        s.replace("meters", "m") for s in context.observation.sentences))  # fmt: skip
    return library.render_initial(dataclasses.replace(context, observation=observation))


if __name__ == "__main__":
    main()
