"""The OpenAI-compatible back-end against a fake chat server on 127.0.0.1 (no network)."""

import base64
import io
import json
import logging
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from PIL import Image

from spacedex.perception import OpenAIChatVLM, Plan, PlannerConfig, TierAwarePlanner
from spacedex.perception.errors import BackendUnavailable

KEY = "sk-test-do-not-log-4242"


def completion(content: str) -> dict:
    return {
        "id": "chatcmpl-1", "object": "chat.completion", "created": 0, "model": "qwen",
        "choices": [{"index": 0, "finish_reason": "stop",
                     "message": {"role": "assistant", "content": content}}],
        "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
    }  # fmt: skip


@pytest.fixture
def server():
    """Replies per request with ``state['reply'](body)``; records requests in ``state['requests']``."""
    state = {"requests": [], "reply": lambda body: "{}"}

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 (http.server naming)
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            state["requests"].append(
                {
                    "path": self.path,
                    "headers": {k.lower(): v for k, v in self.headers.items()},
                    "body": body,
                }
            )
            out = json.dumps(completion(state["reply"](body))).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(out)))
            self.end_headers()
            self.wfile.write(out)

        def log_message(self, *args):
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(
        target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
    )
    thread.start()
    state["url"] = f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    yield state
    httpd.shutdown()
    httpd.server_close()


def sent_image(body) -> np.ndarray:
    url = body["messages"][1]["content"][0]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))


def test_query_sends_data_url_key_and_scales_box(server, monkeypatch, caplog):
    monkeypatch.setenv("SPACEDEX_VLM_API_KEY", KEY)
    # Reply in the sent image's frame: the whole sent image.
    server["reply"] = lambda body: (
        "```json\n"
        + json.dumps({"target": "red can", "bbox_2d": [0, 0, sent_image(body).shape[1], sent_image(body).shape[0]],
                      "confidence": 0.77, "layer": 3})
        + "\n```"
    )  # fmt: skip
    cfg = PlannerConfig(
        backend="openai", openai_base_url=server["url"], openai_model="qwen-vl", send_long_side=112
    )
    backend = OpenAIChatVLM(cfg)
    image = np.random.default_rng(0).integers(0, 255, (72, 128, 3), dtype=np.uint8)
    with caplog.at_level(logging.DEBUG):
        a = backend.query("front", image, "grab the red can")
    assert a.ok and a.confidence == 0.77 and a.layer == 3
    assert a.box == (0.0, 0.0, 128.0, 72.0)  # mapped back to the original 128 x 72
    req = server["requests"][0]
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["authorization"] == f"Bearer {KEY}"
    body = req["body"]
    assert body["model"] == "qwen-vl" and body["temperature"] == 0.0
    assert sent_image(body).shape == (56, 112, 3)  # long side 112, both multiples of 28
    assert "grab the red can" in body["messages"][1]["content"][1]["text"]
    assert "bbox_2d" in body["messages"][1]["content"][1]["text"]
    assert "blocked or surrounded" in body["messages"][0]["content"]
    assert KEY not in repr(backend) and "<redacted" in repr(backend)
    assert KEY not in caplog.text and KEY not in repr(cfg) and KEY not in str(cfg.to_dict())


def test_planner_end_to_end_over_http(server):
    replies = {"left": 0.4, "front": 0.9, "right": 0.6}

    def reply(body):
        # The view is not in the request; the fake tells views apart by image brightness.
        view = {0: "left", 100: "front", 200: "right"}[int(sent_image(body)[0, 0, 0])]
        return json.dumps(
            {"target": "red can", "bbox_2d": [1, 1, 20, 20], "confidence": replies[view]}
        )

    server["reply"] = reply
    cfg = PlannerConfig(backend="openai", openai_base_url=server["url"], send_long_side=56)
    images = {
        v: np.full((40, 60, 3), b, np.uint8)
        for v, b in (("left", 0), ("front", 100), ("right", 200))
    }
    plan = TierAwarePlanner(cfg).plan("grab the red can", images)
    assert isinstance(plan, Plan) and plan.view == "front" and plan.confidence == 0.9
    assert len(server["requests"]) == 3


def test_garbage_reply_is_failed_view(server):
    server["reply"] = lambda body: "Sorry, I can't help with that."
    cfg = PlannerConfig(backend="openai", openai_base_url=server["url"], send_long_side=56)
    a = OpenAIChatVLM(cfg).query("left", np.zeros((30, 30, 3), np.uint8), "grab the can")
    assert a.status == "failed" and "no JSON object" in a.reason


def test_unreachable_endpoint_raises_backend_unavailable_after_retries():
    # Nothing answered on any view: an outage, not a plan that saw nothing (test_backend_faults).
    cfg = PlannerConfig(
        backend="openai", openai_base_url="http://127.0.0.1:9/v1", timeout_s=2, max_retries=1
    )
    planner = TierAwarePlanner(cfg)
    images = {v: np.zeros((30, 30, 3), np.uint8) for v in cfg.views}
    with pytest.raises(BackendUnavailable, match=r"all 6 attempts .*APIConnectionError") as e:
        planner.plan("grab the can", images)
    assert "http://127.0.0.1:9/v1" in str(e.value) and "Qwen" in str(e.value)
