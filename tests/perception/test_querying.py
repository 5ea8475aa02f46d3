import threading
import time

import numpy as np

from spacedex.perception import PlannerConfig, SimGroundedVLM, VLMBackend, query_views
from spacedex.perception.backends import Reply

IMG = np.zeros((20, 30, 3), np.uint8)
GOOD = '{"target": "can", "bbox_2d": [1, 1, 5, 5], "confidence": 0.9}'


class Scripted(VLMBackend):
    """Per-view scripted replies: a float sleeps then answers, an Exception is raised, str returned."""

    name = "scripted"

    def __init__(self, script):
        self.script = {v: list(s) for v, s in script.items()}
        self.calls = {v: 0 for v in script}
        self.lock = threading.Lock()

    def complete(self, view, image, instruction, scene_objects):
        with self.lock:
            self.calls[view] += 1
            step = self.script[view].pop(0) if len(self.script[view]) > 1 else self.script[view][0]
        if isinstance(step, tuple):
            time.sleep(step[0])
            step = step[1]
        if isinstance(step, Exception):
            raise step
        return Reply(step, (30, 20))


def run(backend, views=("left", "front", "right"), timeout=5.0, retries=1, **kw):
    return query_views(
        backend, dict.fromkeys(views, IMG), "grab the can", views, timeout, retries, **kw
    )


def test_parallel_wall_time_is_about_the_slowest_view():
    b = Scripted({v: [(0.2, GOOD)] for v in ("left", "front", "right")})
    t0 = time.perf_counter()
    answers = run(b)
    wall = time.perf_counter() - t0
    assert all(a.ok for a in answers.values())
    assert sum(a.elapsed_s for a in answers.values()) >= 0.6
    assert wall < 0.45, wall


def test_timeout_is_failed_view_and_retries_bounded():
    b = Scripted({"left": [(1.0, GOOD)], "front": [GOOD]})
    t0 = time.perf_counter()
    answers = run(b, views=("left", "front"), timeout=0.1, retries=2)
    assert time.perf_counter() - t0 < 0.6
    left = answers["left"]
    assert left.status == "failed" and left.reason.startswith("timeout")
    assert left.attempts == 3 and b.calls["left"] == 3 and len(left.warnings) == 2
    assert answers["front"].ok and answers["front"].attempts == 1


def test_exception_retried_then_succeeds():
    b = Scripted({"front": [ConnectionError("reset by peer"), GOOD]})
    a = run(b, views=("front",), retries=1)["front"]
    assert a.ok and a.attempts == 2 and "ConnectionError: reset by peer" in a.warnings[0]


def test_exception_exhausts_retries():
    b = Scripted({"front": [RuntimeError("boom")]})
    a = run(b, views=("front",), retries=0)["front"]
    assert a.status == "failed" and a.reason == "RuntimeError: boom" and a.attempts == 1


def test_parse_failure_retry_is_configurable():
    b = Scripted({"front": ["no json here", GOOD]})
    assert run(b, views=("front",), retries=1)["front"].ok
    b = Scripted({"front": ["no json here", GOOD]})
    a = run(b, views=("front",), retries=1, retry_on_parse_failure=False)["front"]
    assert a.status == "failed" and a.attempts == 1 and b.calls["front"] == 1


def test_sim_backend_latency_runs_in_parallel(scene):
    cfg = PlannerConfig(sim_latency_s=0.2, sim_confidence_noise_std=0.0)
    b = SimGroundedVLM(cfg, scene)
    imgs = {v: vt.rgb for v, vt in scene.views.items()}
    t0 = time.perf_counter()
    answers = query_views(b, imgs, "grab the red soda can", cfg.views, 5.0, 0)
    assert time.perf_counter() - t0 < 0.45
    assert answers["left"].ok and answers["right"].status == "not_visible"
