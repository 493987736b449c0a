"""The VLM translator's transport: one JSON POST to an OpenAI-compatible ``/chat/completions`` endpoint.

The HTTP call uses the standard library (``http.client``): one JSON POST needs no new dependency. One deadline
covers the whole request, so a server that trickles its answer cannot hold it longer than the timeout.
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import threading
import time
import urllib.parse
from collections.abc import Sequence
from typing import Any

ENV_BASE_URL = ("RESTRUCT_VLM_BASE_URL", "OPENAI_BASE_URL")
ENV_MODEL = ("RESTRUCT_VLM_MODEL",)
ENV_API_KEY = ("RESTRUCT_VLM_API_KEY", "OPENAI_API_KEY")


class TransportError(Exception):
    """The request did not produce an answer (unreachable, timeout, HTTP error, not JSON)."""

    def __init__(self, message: str, retryable: bool = True) -> None:
        super().__init__(message)
        self.retryable = retryable


def env_value(names: Sequence[str]) -> str | None:
    """The first of the environment variables ``names`` that is set and not empty."""
    for n in names:
        v = os.environ.get(n)
        if v:
            return v
    return None


def _abort(conn: http.client.HTTPConnection) -> None:
    """The deadline passed: shut the socket, so that a blocked read returns at once."""
    sock = conn.sock
    if sock is not None:
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


def _post(url: str, payload: bytes, headers: dict[str, str], timeout: float) -> tuple[int, str, bytes]:
    """POST ``payload``; ``(status, reason, body)``, all within ``timeout`` seconds in total.

    A socket timeout bounds each read, not the request: a server that trickles one byte a second never
    trips it (issue 17, item 4). So one deadline covers connect, headers and body: every read waits at
    most the time left, and a timer shuts the socket at the deadline (header lines are read inside
    http.client, where no per-read timeout can be set). Raises ``TimeoutError`` past the deadline.
    """
    deadline = time.monotonic() + timeout
    parts = urllib.parse.urlsplit(url)
    cls = http.client.HTTPSConnection if parts.scheme == "https" else http.client.HTTPConnection
    conn = cls(parts.hostname or "", parts.port, timeout=timeout)
    timer = threading.Timer(timeout, _abort, (conn,))
    timer.daemon = True
    timer.start()
    try:
        path = parts.path + (f"?{parts.query}" if parts.query else "")
        conn.request("POST", path or "/", body=payload, headers=headers)
        resp = conn.getresponse()
        chunks = []
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            if conn.sock is not None:
                conn.sock.settimeout(left)
            chunk = resp.read1(65536)
            if not chunk:
                break
            chunks.append(chunk)
        return resp.status, str(resp.reason), b"".join(chunks)
    except (OSError, http.client.HTTPException):
        if time.monotonic() >= deadline - 1e-3:
            raise TimeoutError from None
        raise
    finally:
        timer.cancel()
        conn.close()


def chat_completion(
    base_url: str, model: str, api_key: str | None, messages: list[dict[str, Any]], temperature: float, timeout: float
) -> str:
    """One chat-completion request to ``{base_url}/chat/completions``; the answer text, or ``TransportError``."""
    body = {"model": model, "messages": messages, "temperature": temperature}
    headers = {"Content-Type": "application/json"}
    if api_key:
        headers["Authorization"] = f"Bearer {api_key}"
    try:
        status, reason, raw = _post(f"{base_url}/chat/completions", json.dumps(body).encode(), headers, timeout)
    except TimeoutError:
        raise TransportError(f"no complete answer within the timeout of {timeout:g} s") from None
    except (http.client.HTTPException, ConnectionError, OSError, ValueError) as e:
        if isinstance(e, ConnectionRefusedError | socket.gaierror):
            raise TransportError(f"cannot reach {base_url}: {e}") from None
        raise TransportError(f"connection to {base_url} failed: {e!r}") from None
    if status >= 400:
        detail = raw[:300].decode("utf-8", "replace")
        # 4xx other than 408/429 (bad key, bad model) will not change on a retry.
        retry = status in (408, 429) or status >= 500
        raise TransportError(f"HTTP {status} {reason}: {detail}", retryable=retry)
    try:
        data = json.loads(raw)
        content = data["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError):
        raise TransportError(
            f"the endpoint's answer is not an OpenAI chat completion: {raw[:200]!r}", retryable=True
        ) from None
    if isinstance(content, list):  # some servers return content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str):
        raise TransportError(f"the answer's content is not text: {content!r}"[:300])
    return content
