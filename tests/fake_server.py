"""A scripted Chat Completions server on 127.0.0.1 (real sockets, an ephemeral port) for client tests."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit


def completion(
    content="{}", *, finish_reason="stop", usage=(10, 5, 15), model="fake-model", refusal=None
):
    """A Chat Completions response body."""
    message = {"role": "assistant", "content": content}
    if refusal is not None:
        message["refusal"] = refusal
    body = {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "model": model,
        "choices": [{"index": 0, "message": message, "finish_reason": finish_reason}],
    }
    if usage is not None:
        body["usage"] = dict(
            zip(("prompt_tokens", "completion_tokens", "total_tokens"), usage, strict=True)
        )
    return body


def navigation_reply(body):
    """A responder for a whole episode: the initial panorama's reply (forward 1 m) to a long
    prompt, a stop to a step's (its last message is the short step text)."""
    import replies

    short = len(body["messages"][-1]["content"]) < 20
    return "json", 200, completion(replies.step("E") if short else replies.initial(1, 1.0)), {}


class FakeServer:
    """Answers POSTs from a script of actions; records every request.

    Actions: ``("json", status, body, headers)``, ``("raw", status, bytes, headers)``,
    ``("sleep", seconds, action)``, ``("reset",)`` (half a body, then a TCP reset),
    ``("trickle", seconds, bytes)`` (one byte at a time), ``("trickle-headers", seconds)``
    (headers one byte at a time, never finished).
    An empty script answers 500.
    """

    def __init__(self, script=()):
        self.script = list(script)
        self.requests = []
        self.default = None
        self.models = None  # the GET /models action; None: 404, as a server without the list
        self.responder = None  # body -> action, for requests past the script (after default)
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args):
                pass

            def do_GET(self):
                with server._lock:
                    server.requests.append(
                        {"method": "GET", "path": urlsplit(self.path).path,
                         "headers": dict(self.headers.items()), "body": None}
                    )  # fmt: skip
                    action = server.models
                self.act(action or ("json", 404, {"error": {"message": "not found"}}, {}))

            def do_POST(self):
                length = int(self.headers.get("Content-Length", 0))
                raw = self.rfile.read(length)
                parts = urlsplit(self.path)
                with server._lock:
                    server.requests.append(
                        {
                            "path": parts.path,
                            "target": self.path,  # absolute-form through a proxy
                            "query": parse_qs(parts.query),
                            "headers": dict(self.headers.items()),
                            "body": json.loads(raw) if raw else None,
                        }
                    )
                    action = server.script.pop(0) if server.script else server.default
                    if action is None and server.responder is not None:
                        action = server.responder(server.requests[-1]["body"])
                if action is None:
                    action = ("json", 500, {"error": {"message": "script exhausted"}}, {})
                self.act(action)

            def act(self, action):
                kind = action[0]
                if kind == "sleep":
                    time.sleep(action[1])
                    return self.act(action[2])
                if kind == "sse":  # ("sse", [event data strings], seconds between, cut_after)
                    events, interval = action[1], action[2]
                    cut = action[3] if len(action) > 3 else None
                    self.send_response(200)
                    self.send_header("Content-Type", "text/event-stream")
                    self.send_header("Connection", "close")
                    self.end_headers()
                    self.close_connection = True
                    try:
                        for i, data in enumerate(events):
                            if cut is not None and i == cut:
                                self.connection.setsockopt(
                                    socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                                )
                                self.connection.close()
                                return None
                            self.wfile.write(f"data: {data}\n\n".encode())
                            self.wfile.flush()
                            time.sleep(interval)
                    except OSError:
                        pass
                    return None
                if kind == "trickle-headers":  # ("trickle-headers", seconds between bytes)
                    # the status line, then a header one byte at a time that never ends
                    try:
                        self.wfile.write(b"HTTP/1.1 200 OK\r\nX-Slow: ")
                        self.wfile.flush()
                        for _ in range(int(60 / action[1])):
                            self.wfile.write(b"a")
                            self.wfile.flush()
                            time.sleep(action[1])
                    except OSError:
                        pass  # the client gave up: expected
                    self.close_connection = True
                    return None
                if kind == "trickle":  # ("trickle", seconds between bytes, body bytes)
                    data = action[2]
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    try:
                        for byte in data:
                            self.wfile.write(bytes([byte]))
                            self.wfile.flush()
                            time.sleep(action[1])
                    except OSError:
                        pass  # the client gave up: expected
                    return None
                if kind == "reset":
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", "1000")
                    self.end_headers()
                    self.wfile.write(b'{"choices": [')
                    self.wfile.flush()
                    self.connection.setsockopt(
                        socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0)
                    )
                    self.connection.close()
                    self.close_connection = True
                    return None
                status, payload, headers = action[1], action[2], action[3]
                data = payload if kind == "raw" else json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                for key, value in headers.items():
                    self.send_header(key, value)
                self.end_headers()
                self.wfile.write(data)
                return None

        class Server(ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request, client_address):
                pass  # a client that timed out closed its end: expected in these tests

        self.httpd = Server(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self):
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


def sse_events(text, *, pieces=8, usage=(100, 20, 120), cached=0, model="fake-model", done=True):
    """The server-sent events of a streamed completion of ``text``, in ``pieces`` deltas."""
    step = max(1, len(text) // pieces)
    chunks = [text[i : i + step] for i in range(0, len(text), step)]
    events = [
        json.dumps({"model": model, "choices": [{"index": 0, "delta": {"role": "assistant"}}]})
    ]
    for chunk in chunks:
        events.append(
            json.dumps({"model": model, "choices": [{"index": 0, "delta": {"content": chunk}}]})
        )
    events.append(
        json.dumps(
            {"model": model, "choices": [{"index": 0, "delta": {}, "finish_reason": "stop"}]}
        )
    )
    if usage is not None:
        details = {"cached_tokens": cached}
        events.append(json.dumps({"model": model, "choices": [], "usage": {
            "prompt_tokens": usage[0], "completion_tokens": usage[1], "total_tokens": usage[2],
            "prompt_tokens_details": details}}))  # fmt: skip
    if done:
        events.append("[DONE]")
    return events


class TokenLimited:
    """A provider's tokens-per-minute limit in front of ``inner`` (a responder): a bucket of
    ``burst`` tokens refilled at ``tpm / 60`` a second; each request is charged ``cost`` tokens
    when it arrives (as OpenAI counts a request's tokens against the limit). Over the limit: a
    429 with ``Retry-After`` (whole seconds, rounded up) and the ``x-ratelimit-*`` headers;
    within it, the inner reply with those headers. Counts what it served and refused."""

    def __init__(self, inner, tpm, cost, burst=None, clock=time.monotonic):
        self.inner, self.tpm, self.cost = inner, float(tpm), float(cost)
        self.burst = float(tpm if burst is None else burst)
        self.level, self.clock = self.burst, clock
        self.at = clock()
        self.served = self.refused = 0
        self.first = self.last = None

    def _headers(self):
        rate = self.tpm / 60.0
        return {
            "x-ratelimit-limit-tokens": str(int(self.tpm)),
            "x-ratelimit-remaining-tokens": str(max(0, int(self.level))),
            "x-ratelimit-reset-tokens": f"{max(0.0, (self.burst - self.level) / rate):.3f}s",
        }

    def __call__(self, body):
        now = self.clock()
        self.level = min(self.burst, self.level + (now - self.at) * self.tpm / 60.0)
        self.at = now
        self.first = now if self.first is None else self.first
        if self.level < self.cost:
            self.refused += 1
            wait = (self.cost - self.level) * 60.0 / self.tpm
            headers = {**self._headers(), "retry-after": str(max(1, int(-(-wait // 1))))}
            return ("json", 429, {"error": {"message": "Rate limit reached for tokens"}}, headers)
        self.level -= self.cost
        self.served += 1
        self.last = now
        kind, status, payload, headers = self.inner(body)
        return (kind, status, payload, {**headers, **self._headers()})
