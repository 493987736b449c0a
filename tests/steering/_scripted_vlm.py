"""A scripted OpenAI-compatible chat server on loopback, for the VLM translator tests."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class ScriptedVLM:
    """An OpenAI-compatible /chat/completions server answering from a script.

    Each script entry is the answer's content (str), or a dict with ``sleep`` (seconds
    before answering), ``status`` (HTTP status) and/or ``body`` (raw response body).
    After the script runs out, the last entry repeats. Every request body is recorded.
    """

    def __init__(self, script: list) -> None:
        self.script = list(script)
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        vlm = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:  # noqa: N802 - http.server's naming
                body = self.rfile.read(int(self.headers["Content-Length"]))
                vlm.requests.append(json.loads(body))
                vlm.headers.append(dict(self.headers))
                entry = vlm.script.pop(0) if len(vlm.script) > 1 else vlm.script[0]
                if isinstance(entry, str):
                    entry = {"content": entry}
                time.sleep(entry.get("sleep", 0.0))
                status = entry.get("status", 200)
                raw = entry.get("body")
                if raw is None:
                    raw = json.dumps({"choices": [{"message": {"role": "assistant", "content": entry["content"]}}]})
                data = raw.encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (timeout test)
                    pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self) -> ScriptedVLM:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()

    def last_user_text(self, i: int) -> str:
        content = self.requests[i]["messages"][-1]["content"]
        return content if isinstance(content, str) else " ".join(p.get("text", "") for p in content)
