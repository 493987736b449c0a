"""The VLM translator against a real HTTP server on loopback with scripted answers."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest
from _scripted_vlm import ScriptedVLM
from _steering_skeleton import RED, make_skeleton

from lerobot_restruct.steering.errors import SteeringError, TranslatorError
from lerobot_restruct.steering.translator import VLMTranslator
from lerobot_restruct.steering.vlm_answers import AnswerError, parse_refinement_answer, resolve_cluster
from lerobot_restruct.steering.vlm_prompts import pick_representatives

YES_TEMPLATE = (
    "YES\nCluster: c3\nNumber of sub-clusters: 2\n"
    "- c3-1: images {a}, criterion: red\n- c3-2: images {b}, criterion: blue"
)


def translator(url: str, **kw) -> VLMTranslator:
    kw.setdefault("max_retries", 2)
    kw.setdefault("timeout", 5.0)
    return VLMTranslator(base_url=url, model="test-vlm", api_key="sk-test", **kw)


def red_blue_split(sk, n: int = 4) -> tuple[list[int], list[int]]:
    """1-based representative indices of c3 that are red / blue (features y > 0 are red)."""
    rows = pick_representatives(sk, "c3", n)
    red = [i for i, r in enumerate(rows, start=1) if sk.alphabet.features[r][1] > 0]
    blue = [i for i, r in enumerate(rows, start=1) if sk.alphabet.features[r][1] <= 0]
    return red, blue


# -- strict parsing of query 1 -------------------------------------------------------------
COUNTS = {"c0": 3, "c1": 4, "c3": 4}


def test_refinement_answer_no_and_yes() -> None:
    assert parse_refinement_answer("NO", COUNTS) is None
    assert parse_refinement_answer("  no \n", COUNTS) is None
    r = parse_refinement_answer(
        "YES\nCluster: C_3\nNumber of sub-clusters: 2\nAssignment (image indices in [1, N]):\n"
        "- C_3-1: images 1, 3, criterion: the red cube is held\n- C_3-2: images [2, 4], criterion: the blue one",
        COUNTS,
    )
    assert r is not None and r.symbol == "c3" and r.groups == [[1, 3], [2, 4]]
    assert r.criteria == ["the red cube is held", "the blue one"]


@pytest.mark.parametrize(
    ("answer", "why"),
    [
        ("", "empty"),
        ("Sure! NO", "first line"),
        ("NO\nbecause nothing differs", "nothing else"),
        ("YES\nCluster: c7\nNumber of sub-clusters: 2\n- c7-1: images 1, criterion: a\n- c7-2: images 2, criterion: b",
         "does not exist"),
        ("YES\nCluster: c3\nNumber of sub-clusters: 1\n- c3-1: images 1, 2, 3, 4, criterion: all", "at least 2"),
        ("YES\nCluster: c3\nNumber of sub-clusters: 3\n- c3-1: images 1, 2, criterion: a\n- c3-2: images 3, 4, "
         "criterion: b", "3 but 2"),
        (YES_TEMPLATE.format(a="1, 2", b="2, 3, 4"), "exactly once"),
        (YES_TEMPLATE.format(a="1, 2", b="3"), "in no sub-cluster"),
        (YES_TEMPLATE.format(a="1, 2", b="3, 4, 5"), "outside 1..4"),
        ("YES\nCluster: c3\nNumber of sub-clusters: 2\n- c3-2: images 1, 2, criterion: a\n- c3-1: images 3, 4, "
         "criterion: b", "numbered"),
        ("YES\nCluster: c3\nNumber of sub-clusters: 2\n- c3-1: 1, 2 red\n- c3-2: images 3, 4, criterion: b",
         "does not match"),
        ("YES\nCluster: c3\nNumber of sub-clusters: 2\n- c1-1: images 1, 2, criterion: a\n- c3-2: images 3, 4, "
         "criterion: b", "another cluster"),
    ],
)
def test_refinement_answer_rejects(answer: str, why: str) -> None:
    with pytest.raises(AnswerError, match=why):
        parse_refinement_answer(answer, COUNTS)


def test_resolve_cluster_names() -> None:
    syms = ["c0", "c3_1", "c3_2", "noise"]
    assert resolve_cluster("C_3_1", syms) == "c3_1"
    assert resolve_cluster("NOISE", syms) == "noise"
    with pytest.raises(AnswerError, match="does not exist"):
        resolve_cluster("c3", syms)


# -- the two queries over HTTP --------------------------------------------------------------
def test_no_then_formula() -> None:
    sk = make_skeleton()
    before = json.dumps(sk.to_json(), sort_keys=True)
    with ScriptedVLM(["NO", "G_not_c2"]) as vlm:
        out = translator(vlm.url).translate("never carry anything", sk)
    assert out.refinement is None and out.skeleton is sk
    assert out.formula_text == "G_not_c2" and out.tries == {"cluster refinement": 1, "LTL translation": 1}
    assert json.dumps(sk.to_json(), sort_keys=True) == before
    # The request follows the OpenAI chat API and carries the key, the clusters and the preference.
    req = vlm.requests[0]
    assert req["model"] == "test-vlm" and req["messages"][0]["role"] == "user"
    assert vlm.headers[0]["Authorization"] == "Bearer sk-test"
    prompt = vlm.last_user_text(0)
    for needle in ("never carry anything", "c0, c1, c2, c3", "[CLUSTER: c3]", "c3 image 4", "Trajectory 1:",
                   "stack one cube on the green pad", "NO"):
        assert needle in prompt
    assert "G_not_X" not in prompt and "not_X" in vlm.last_user_text(1)


def test_yes_partition_refines_the_cluster() -> None:
    sk = make_skeleton()
    red, blue = red_blue_split(sk)
    assert red and blue
    answer = YES_TEMPLATE.format(a=", ".join(map(str, red)), b=", ".join(map(str, blue)))
    with ScriptedVLM([answer, "F_c3_1"]) as vlm:
        out = translator(vlm.url).translate("stack the red cube", sk)
    assert out.refinement is not None and out.refinement.symbol == "c3"
    assert out.skeleton.alphabet.symbols == ["c0", "c1", "c2", "c3_1", "c3_2"]
    # Every red stored frame of c3 went to c3_1 (its nearest representatives are red), blue to c3_2.
    alpha = out.skeleton.alphabet
    for (ep, _), sym in zip(alpha.feature_frames, alpha.feature_symbols, strict=True):
        if sym.startswith("c3"):
            assert sym == ("c3_1" if ep in RED else "c3_2")
    assert sk.alphabet.symbols == ["c0", "c1", "c2", "c3"]  # the input is untouched
    # Query 2 runs on the refined alphabet.
    assert "c3_1, c3_2" in vlm.last_user_text(1)


def test_malformed_answers_are_retried_with_a_correction() -> None:
    sk = make_skeleton()
    script = [
        YES_TEMPLATE.format(a="1, 2", b="2, 3, 4"),  # image 2 twice
        "NO",
        "The formula is:\nF_c3",  # prose around the formula
        "F_c9",  # unknown atom
        "F_c3",
    ]
    with ScriptedVLM(script) as vlm:
        out = translator(vlm.url, max_retries=2).translate("finish the task", sk)
    assert out.tries == {"cluster refinement": 2, "LTL translation": 3}
    assert len(vlm.requests) == 5
    # Each retry sends the bad answer back with what was wrong.
    assert "exactly once" in vlm.last_user_text(1)
    assert vlm.requests[1]["messages"][-2] == {"role": "assistant", "content": script[0]}
    assert "2 lines" in vlm.last_user_text(3)
    assert "c9" in vlm.last_user_text(4)
    assert out.formula_text == "F_c3"


def test_always_bad_answers_raise_after_max_retries() -> None:
    sk = make_skeleton()
    with ScriptedVLM(["Let me think about this. Cluster 3 looks relevant."]) as vlm:
        with pytest.raises(TranslatorError) as e:
            translator(vlm.url, max_retries=2).translate("finish the task", sk)
    assert len(vlm.requests) == 3 and e.value.tries == 3
    assert e.value.query == "cluster refinement" and len(e.value.answers) == 3
    msg = str(e.value)
    assert "cluster refinement" in msg and "3 tries" in msg and "Let me think" in msg
    assert isinstance(e.value, SteeringError)


def test_timeout_raises() -> None:
    sk = make_skeleton()
    with ScriptedVLM([{"sleep": 1.5, "content": "NO"}]) as vlm:
        t0 = time.perf_counter()
        with pytest.raises(TranslatorError, match="timeout") as e:
            translator(vlm.url, timeout=0.2, max_retries=1).translate("finish the task", sk)
        assert time.perf_counter() - t0 < 1.4
    assert e.value.tries == 2


class _Trickle:
    """A loopback server that answers every connection one byte every ``pause`` seconds, headers included."""

    def __init__(self, pause: float = 0.2) -> None:
        self.pause = pause
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(0.1)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}/v1"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        body = json.dumps({"choices": [{"message": {"content": "NO"}}]}).encode()
        answer = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: %d\r\n\r\n%s" % (
            len(body), body)
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            with conn:
                try:
                    conn.recv(65536)
                    for i in range(len(answer)):
                        if self.stop.wait(self.pause):
                            return
                        conn.sendall(answer[i:i + 1])
                except OSError:
                    continue  # the client gave up

    def __enter__(self) -> _Trickle:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


def test_timeout_bounds_each_requests_total_time() -> None:
    # Issue 17, item 4: a server sending 1 byte a second kept each socket read under the timeout, so
    # "--vlm.timeout 2 --vlm.max_retries 0" returned after 133 s. The timeout is a deadline per request.
    with _Trickle(pause=0.1) as server:
        t0 = time.perf_counter()
        with pytest.raises(TranslatorError, match="no complete answer within the timeout of 0.5 s") as e:
            translator(server.url, timeout=0.5, max_retries=0).translate("finish the task", make_skeleton())
        elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, f"took {elapsed:.1f} s with a 0.5 s timeout"
    assert e.value.tries == 1


def test_unreachable_endpoint_raises() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(TranslatorError, match="cannot reach") as e:
        translator(f"http://127.0.0.1:{port}/v1", max_retries=1).translate("finish the task", make_skeleton())
    assert e.value.tries == 2


def test_http_errors_and_non_json() -> None:
    sk = make_skeleton()
    # An auth error will not change on a retry: reported after one try.
    with ScriptedVLM([{"status": 401, "body": '{"error": "bad key"}'}]) as vlm:
        with pytest.raises(TranslatorError, match="HTTP 401") as e:
            translator(vlm.url).translate("finish the task", sk)
    assert e.value.tries == 1 and len(vlm.requests) == 1
    # A server error and a body that is no chat completion are retried.
    with ScriptedVLM([{"status": 503, "body": "busy"}, {"body": "<html>"}, "NO", "F_c3"]) as vlm:
        out = translator(vlm.url, max_retries=2).translate("finish the task", sk)
    assert out.tries["cluster refinement"] == 3 and out.formula_text == "F_c3"


def test_configuration_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("RESTRUCT_VLM_BASE_URL", "OPENAI_BASE_URL", "RESTRUCT_VLM_MODEL", "RESTRUCT_VLM_API_KEY",
                 "OPENAI_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(TranslatorError, match="RESTRUCT_VLM_BASE_URL"):
        VLMTranslator()
    monkeypatch.setenv("OPENAI_BASE_URL", "http://127.0.0.1:9/v1/")
    with pytest.raises(TranslatorError, match="RESTRUCT_VLM_MODEL"):
        VLMTranslator()
    monkeypatch.setenv("RESTRUCT_VLM_MODEL", "m")
    monkeypatch.setenv("OPENAI_API_KEY", "k")
    t = VLMTranslator()
    assert (t.base_url, t.model, t.api_key) == ("http://127.0.0.1:9/v1", "m", "k")
    with pytest.raises(TranslatorError, match="http://"):
        VLMTranslator(base_url="localhost:8000")


def test_representatives_spread_over_the_cluster() -> None:
    sk = make_skeleton()
    rows = pick_representatives(sk, "c3", 4)
    assert len(rows) == 4 == len(set(rows))
    assert all(sk.alphabet.feature_symbols[r] == "c3" for r in rows)
    red, blue = red_blue_split(sk)
    assert red and blue  # farthest-point sampling reaches both modes


def test_images_from_the_dataset_are_sent(tmp_path) -> None:
    """With a dataset that has observation.image, each cluster's representatives go out as PNG data URLs."""
    import base64
    import io

    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from PIL import Image

    sk = make_skeleton()
    root = tmp_path / "ds"
    ds = LeRobotDataset.create(
        "local/images", fps=10, root=root, use_videos=False,
        features={
            "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
            "observation.image": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
            "action": {"dtype": "float32", "shape": (2,), "names": None},
        },
    )
    for tr in sk.trajectories:
        for t in range(len(tr)):
            # The image encodes (episode, frame): red channel = episode * 40, green = frame * 20.
            img = np.zeros((8, 8, 3), np.uint8)
            img[..., 0], img[..., 1] = tr.episode * 40, t * 20
            ds.add_frame({"observation.state": np.asarray(tr.features[t], np.float32), "observation.image": img,
                          "action": np.asarray(tr.actions[t], np.float32), "task": "stack the blocks"})
        ds.save_episode()
    ds.finalize()
    # The dataset and the task description are found through the skeleton's provenance, as extraction records it.
    sk.meta = {"dataset": {"root": str(root), "repo_id": "local/images", "episodes": 5}}
    with ScriptedVLM(["NO", "F_c3"]) as vlm:
        translator(vlm.url, images_per_cluster=3).translate("finish", sk)
    content = vlm.requests[0]["messages"][0]["content"]
    assert isinstance(content, list)
    urls = [p["image_url"]["url"] for p in content if p["type"] == "image_url"]
    # N = 3 images per cluster, except c0, whose stored states are all identical: one representative.
    assert len(urls) == 1 + 3 * 3
    assert all(u.startswith("data:image/png;base64,") for u in urls)
    # The c3 images are the frames of the representatives picked for c3, in order.
    rows = pick_representatives(sk, "c3", 3)
    for url, row in zip(urls[-3:], rows, strict=True):
        ep, frame = sk.alphabet.feature_frames[row]
        px = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
        assert tuple(px[0, 0, :2]) == (ep * 40, frame * 20)
    texts = " ".join(p.get("text", "") for p in content)
    assert "[IMAGES: c3]" in texts and "c3 image 3:" in texts
    assert "## Task\nstack the blocks" in texts
