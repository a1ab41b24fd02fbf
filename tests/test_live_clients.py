"""The live view checked by real clients during one simulated session: headless Chromium drives
the page (over the DevTools protocol: DOM reads and a screenshot) and a WebSocket client
subscribes to the Foxglove stream and decodes what it sends.

Chromium is Debian's ``chromium`` package; .ci/run installs it. Every wait is bounded and every
port is chosen by the system (port 0)."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.demo import demo_rig
from hybrid_handeye.acquire.live.foxglove_stream import FoxgloveStream
from hybrid_handeye.acquire.live.observer import Observers
from hybrid_handeye.acquire.live.server import LiveServer
from hybrid_handeye.acquire.live.state import LiveState
from hybrid_handeye.acquire.live.subprotocols import PROTOCOLS
from hybrid_handeye.acquire.session import run_session
from hybrid_handeye.recordings import foxglove as fx
from hybrid_handeye.recordings import schemas
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import parse_rig

from tests.support.foxglove_client import FoxgloveClient
from tests.support.live_estimates import pair_estimates

SESSION_TIMEOUT_S = 240
GROUPS, MOVES = 2, 3

# What the page shows, read from its DOM (one object per call).
DOM_JS = """(() => {
  const cams = {};
  for (const card of document.querySelectorAll('.camera')) {
    const img = card.querySelector('img');
    cams[card.dataset.camera] = {
      badge: card.querySelector('.badge').className.replace('badge ', ''),
      corners: card.querySelector('.corners').textContent,
      sharpness: card.querySelector('.sharpness').textContent,
      image_seq: Number(img.dataset.seq), image_width: img.naturalWidth,
      circles: Array.from(card.querySelectorAll('circle.corner')).map(c => [Number(c.getAttribute('cx')),
                                                                             Number(c.getAttribute('cy'))]),
      coverage: card.querySelectorAll('polygon.coverage').length,
    };
  }
  return {seq: Number(document.body.dataset.seq || -1), group: document.getElementById('group').textContent,
          move: document.getElementById('move').textContent, phase: document.getElementById('phase').textContent,
          link: document.getElementById('link').textContent, cameras: cams,
          sigmas: Array.from(document.querySelectorAll('#estimates td.sigma')).map(td => td.textContent),
          marks: Array.from(document.querySelectorAll('#estimates td.sigma'))
            .map(td => getComputedStyle(td, '::after').content),
          arm_notes: Array.from(document.querySelectorAll('#arm-notes li')).map(li => (
            {pair: li.dataset.pair, text: li.textContent, exact: li.classList.contains('exact')})),
          planned: document.querySelectorAll('#planned li').length};
})()"""


def arm_note(e: dict) -> str:
    """The note the page shows under the estimates table for a pair, from its /state.json entry."""
    head = f"{e['wrist']}+{e['fixed']} 1-sigma: {e['arm']}"
    if not e["arm_modelled"]:
        return f"\u26a0 {head}; the arm's error is not in it"
    floors = ", ".join(f"{c['camera']} {c['arm_floor_mm']:.2f} mm" for c in e["cameras"])
    return f"{head} (the arm's share alone: {floors})"


class Chromium:
    """Headless Chromium driven over the DevTools protocol (its port chosen by the system)."""

    def __init__(self, profile: Path):
        from websockets.sync.client import connect

        exe = shutil.which("chromium") or shutil.which("chromium-browser")
        if exe is None:
            raise RuntimeError("Chromium is not installed: the browser test drives Debian's 'chromium' package, "
                               "which .ci/run installs (apt-get install -y chromium).")
        self.proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
             "--disable-extensions", "--disable-background-networking", "--window-size=1280,1000",
             "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.exists() and port_file.read_text().count("\n") >= 1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError("Chromium did not start its DevTools endpoint within 30 s")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        self.port = port
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
        page = next(t for t in targets if t["type"] == "page")
        self.ws = contextlib.ExitStack().enter_context(
            connect(page["webSocketDebuggerUrl"], open_timeout=10, max_size=64 * 2**20))
        self._id = 0

    def call(self, method: str, timeout: float = 20, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r["result"].get("value")

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ws.close()
        self.proc.kill()
        self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def live_run():
    """One simulated session with the page and the Foxglove stream running, watched by Chromium
    and a Foxglove WebSocket client. Returns what each of them saw."""
    tmp = Path(tempfile.mkdtemp(prefix="live_view_"))
    rig = parse_rig(demo_rig(3, GROUPS, MOVES))
    state = LiveState()
    server = LiveServer(state, 0)
    stream = FoxgloveStream(0, cameras=list(rig.cameras))
    print(f"live view on port {server.port}, Foxglove stream on port {stream.port}")
    out = {"server_port": server.port, "foxglove_port": stream.port, "dom": [], "states": [],
           "browser_error": None, "recording": tmp / "live.mcap"}
    browser = None
    try:
        browser = Chromium(tmp / "profile")
        browser.call("Page.enable")
        browser.call("Page.navigate", url=server.url)
    except Exception as exc:
        out["browser_error"] = str(exc)
        browser = None
    client = FoxgloveClient(stream.url, run_for_s=SESSION_TIMEOUT_S + 60)
    client.start()
    result: dict = {}
    # the stream advertises its channels when the session starts; a viewer that subscribes later
    # misses what was sent before (as Foxglove would): hold the session until the server has
    # registered the client's subscriptions to every camera's channels (not only until the client
    # has sent them), for at most 20 s (a loaded machine connects slowly)
    advertise = stream.started

    def started_then_wait(rig, *args):
        advertise(rig, *args)
        topics = [schemas.camera_topic(n, k) for n in rig.cameras for k in ("image", "corners", "calibration")]
        deadline = time.monotonic() + 20
        while not all(stream.watched(t) for t in topics) and time.monotonic() < deadline:
            time.sleep(0.01)
        out["unwatched"] = [t for t in topics if not stream.watched(t)]

    stream.started = started_then_wait
    # after each capture the session waits (at most 5 s) until the page has shown it, so the DOM
    # reads below see every update however loaded the machine is, not only those a timer catches
    shown = {"seq": -1}
    page_caught_up = threading.Condition()
    captured = stream.captured

    def captured_then_wait_for_page(*args):
        captured(*args)
        if browser is not None:
            target = state.snapshot()["seq"]
            with page_caught_up:
                page_caught_up.wait_for(lambda: shown["seq"] >= target, timeout=5)

    stream.captured = captured_then_wait_for_page

    def session():
        try:
            result["summary"] = run_session(rig, out["recording"], groups=GROUPS, progress=state.progress,
                                            observer=Observers([state, stream]))
        except BaseException as exc:
            result["error"] = exc

    started = time.monotonic()
    worker = threading.Thread(target=session, daemon=True)
    worker.start()
    try:
        while worker.is_alive() and time.monotonic() - started < SESSION_TIMEOUT_S:
            time.sleep(0.1)
            if browser is not None:
                dom = browser.evaluate(DOM_JS)
                out["dom"].append(dom)
                with page_caught_up:
                    shown["seq"] = dom["seq"] if dom else -1
                    page_caught_up.notify_all()
        worker.join(timeout=1)
        assert not worker.is_alive(), f"the simulated session did not end within {SESSION_TIMEOUT_S} s"
        if "error" in result:
            raise result["error"]
        out["summary"] = result["summary"]
        final = state.snapshot()
        out["final_state"] = final
        out["state_json"] = json.load(urllib.request.urlopen(server.url + "state.json", timeout=10))
        if browser is not None:
            deadline = time.monotonic() + 15
            dom = browser.evaluate(DOM_JS)
            while dom["seq"] != final["seq"] and time.monotonic() < deadline:
                time.sleep(0.2)
                dom = browser.evaluate(DOM_JS)
            out["final_dom"] = dom
            shot = browser.call("Page.captureScreenshot", format="png")
            out["screenshot"] = base64.b64decode(shot["data"])
            keep = os.environ.get("HANDEYE_LIVE_SCREENSHOT")  # docs/live_view.png is made this way
            if keep:
                Path(keep).write_bytes(out["screenshot"])
        out["stream_closing_at"] = time.monotonic()
        stream.close()
        client.join(timeout=15)
        out["fox"] = client
        yield out
    finally:
        if browser is not None:
            browser.close()
        server.close()
        stream.close(timeout=1)
        shutil.rmtree(tmp, ignore_errors=True)


def test_browser_page_updates_and_matches_state_json(live_run):
    if live_run["browser_error"]:
        pytest.fail(live_run["browser_error"])
    doms = [d for d in live_run["dom"] if d and d["cameras"]]
    assert len(doms) >= 5, f"the page showed cameras in only {len(doms)} of {len(live_run['dom'])} reads"
    # images and overlays update while the session runs
    for cam in ("wrist", "fixed"):
        seqs = [d["cameras"][cam]["image_seq"] for d in doms]
        assert len(set(seqs)) >= 3, f"{cam}: the page showed only images {sorted(set(seqs))}"
        assert seqs == sorted(seqs), f"{cam}: the image went back in time: {seqs}"
        overlays = {json.dumps(d["cameras"][cam]["circles"]) for d in doms if d["cameras"][cam]["circles"]}
        assert len(overlays) >= 3, f"{cam}: the corner overlay changed only {len(overlays)} times"
    assert any(d["phase"] == "placing" for d in doms) and any(d["phase"] == "moving" for d in doms)

    # once the session is over the page shows exactly /state.json
    dom, state = live_run["final_dom"], live_run["state_json"]
    assert dom["seq"] == state["seq"], "the page did not catch up with the last state within 15 s"
    assert dom["link"] == "live"
    ss = state["session"]
    assert dom["group"] == f"{ss['position']} of {ss['n_groups']}"
    assert dom["move"] == f"{ss['move']} of {ss['n_moves']}" and ss["move"] == MOVES
    assert dom["planned"] == len(state["planned"]) > 0
    for name, cam in state["cameras"].items():
        shown = dom["cameras"][name]
        assert shown["badge"] == cam["seen"]
        assert shown["corners"] == f"{cam['corners']}/{state['board']['corners']} corners"
        assert shown["image_seq"] == cam["image_seq"] > 0
        assert shown["image_width"] == 480  # downscaled from 960
        np.testing.assert_allclose(shown["circles"], np.array(cam["corners_px"]) + 0.5, atol=1e-6)
        assert shown["coverage"] == len(cam["coverage"])
    assert state["cameras"]["fixed"]["coverage"], "no coverage outline on the fixed camera"
    sig = [c for e in state["estimates"] for c in e["cameras"]]
    assert len(dom["sigmas"]) == len(sig) == 2
    for text, c in zip(dom["sigmas"], sig):
        assert text == f"{c['sigma_mm']:.2f} mm / {c['sigma_deg']:.3f} deg"
    # under each pair, what its 1-sigma includes: the simulated UR5's accuracy and its share alone
    assert dom["arm_notes"] == [{"pair": f"{e['wrist']}+{e['fixed']}", "text": arm_note(e), "exact": False}
                                for e in state["estimates"]]
    assert dom["marks"] == ["none", "none"]

    # the screenshot shows the images with the green corner marks drawn over them
    shot = cv2.imdecode(np.frombuffer(live_run["screenshot"], np.uint8), cv2.IMREAD_COLOR)
    assert shot is not None and shot.shape[1] == 1280
    b, g, r = (shot[..., k].astype(int) for k in range(3))
    green = (g > 180) & (r < 110) & (b < 140)
    assert green.sum() > 200, f"only {green.sum()} green corner-mark pixels in the screenshot"
    assert shot.std() > 20, "the screenshot is nearly uniform"


def test_page_says_what_each_sigma_includes(tmp_path):
    """A pair whose 1-sigma includes the arm's accuracy gets a note with the arm's share per
    camera; a pair whose arm is taken as exact gets a marked note and a marker by each sigma."""
    state = LiveState()
    state.estimated(pair_estimates(), 2)
    with LiveServer(state, 0) as server:
        browser = Chromium(tmp_path / "profile")
        try:
            browser.call("Page.enable")
            browser.call("Page.navigate", url=server.url)
            deadline = time.monotonic() + 20
            dom = browser.evaluate(DOM_JS)
            while (dom is None or dom["seq"] != state.seq) and time.monotonic() < deadline:
                time.sleep(0.1)
                dom = browser.evaluate(DOM_JS)
        finally:
            browser.close()
    assert dom["seq"] == state.seq, "the page did not show the state within 20 s"
    assert dom["sigmas"] == ["0.61 mm / 0.050 deg", "0.70 mm / 0.040 deg", "0.08 mm / 0.030 deg",
                             "0.09 mm / 0.020 deg"]
    assert dom["marks"] == ["none", "none", '" \u26a0"', '" \u26a0"']
    assert dom["arm_notes"] == [
        {"pair": "wrist+fixed", "exact": False,
         "text": "wrist+fixed 1-sigma: with the UR5's kinematic accuracy (the arm's share alone: wrist 0.46 mm, "
                 "fixed 0.50 mm)"},
        {"pair": "wrist+fixed2", "exact": True,
         "text": "\u26a0 wrist+fixed2 1-sigma: the arm taken as exact (no joint angles in the recording); the arm's "
                 "error is not in it"}]
    assert [arm_note(e) for e in state.snapshot()["estimates"][:2]] == [n["text"] for n in dom["arm_notes"]]


def test_state_json_reports_the_session(live_run):
    state, summary = live_run["state_json"], live_run["summary"]
    assert state["session"]["phase"] == "estimated"
    assert state["session"]["groups_completed"] == summary.groups_completed == GROUPS
    assert state["session"]["samples"] == summary.samples
    rec = open_recording(live_run["recording"])
    last = list(rec.iter_samples(load_images=False))[-1]
    for name, cam in state["cameras"].items():
        view = last.views[name]
        assert cam["corners"] == view.detection.count
        assert cam["capture_time_ns"] == view.host_time_ns
        assert cam["sharpness"] > 5 and cam["accepted"] == view.accepted
        # the board outline of the fixed camera encloses the corners it saw
    fixed = state["cameras"]["fixed"]
    poly = np.array(fixed["coverage"][-1]["outline"], np.float32)
    inside = [cv2.pointPolygonTest(poly, (float(u), float(v)), False) > 0 for u, v in fixed["corners_px"]]
    assert all(inside)
    est = {c["camera"]: c for e in state["estimates"] for c in e["cameras"]}
    for name, T in summary.truth.items():
        err = np.linalg.norm(np.array(est[name]["t_mm"]) - T[:3, 3] * 1e3)
        assert err < 15, f"{name}: live estimate {err:.1f} mm from the truth"
        assert 0 < est[name]["sigma_mm"] < 15
        # the simulated UR5 reports its joints: the 1-sigma includes its kinematic accuracy,
        # whose share alone is part of the 1-sigma
        assert 0 < est[name]["arm_floor_mm"] <= est[name]["sigma_mm"]
    assert all(e["arm_modelled"] and e["arm"] == "with the UR5's kinematic accuracy" for e in state["estimates"])


def test_foxglove_stream_decodes(live_run):
    client, summary = live_run["fox"], live_run["summary"]
    assert client.error is None, client.error
    assert not live_run["unwatched"], f"the server had not registered the viewer on {live_run['unwatched']} in 20 s"
    # the server kept the viewer until the stream closed (a slow viewer dropped early sees nothing)
    assert client.closed_at is None or client.closed_at >= live_run["stream_closing_at"], \
        f"the server closed the viewer's connection before the stream closed: {client.close_reason}"
    msgs = client.messages
    rec = open_recording(live_run["recording"])
    samples = list(rec.iter_samples(load_images=False))
    # the channels are the recording's: same topics, schema names and schema text
    from mcap.reader import make_reader

    with open(live_run["recording"], "rb") as f:
        summ = make_reader(f).get_summary()
    recorded = {c.topic: summ.schemas[c.schema_id] for c in summ.channels.values()}
    for ch in client.channels.values():
        assert ch["topic"] in recorded, ch["topic"]
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == recorded[ch["topic"]].name
        assert json.loads(ch["schema"]) == json.loads(recorded[ch["topic"]].data)
    import jsonschema

    for cam in ("wrist", "fixed"):
        images = msgs[f"/{cam}/image"]
        assert len(images) >= len(samples), f"{cam}: {len(images)} images for {len(samples)} samples"
        for _, m in images[:: max(1, len(images) // 4)]:
            jsonschema.validate(m, schemas.SCHEMAS["foxglove.CompressedImage"])
            img = cv2.imdecode(np.frombuffer(fx.image_bytes(m), np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (540, 960, 3) and m["format"] == "jpeg"
        notes = msgs[f"/{cam}/corners"]
        assert len(notes) == len(images)
        counts = []
        for _, m in notes:
            jsonschema.validate(m, schemas.SCHEMAS["foxglove.ImageAnnotations"])
            pts = [(p["x"], p["y"]) for a in m["points"] for p in a["points"]]
            counts.append(len(pts))
            assert all(0 <= x <= 960 and 0 <= y <= 540 for x, y in pts)
        recorded_counts = [s.views[cam].detection.count for s in samples]
        # every recorded view's corner count appears, in order, among the streamed ones
        it = iter(counts)
        assert all(any(c == n for c in it) for n in recorded_counts)
        cal = msgs[f"/{cam}/calibration"][-1][1]
        assert cal["width"] == 960 and cal["K"][0] > 700
    tfs = [m for _, m in msgs["/tf"]]
    for m in tfs[:20]:
        jsonschema.validate(m, schemas.SCHEMAS["foxglove.FrameTransform"])
    tcp = [fx.transform_matrix(m) for m in tfs if (m["parent_frame_id"], m["child_frame_id"]) == ("base", "tcp")]
    for s in samples:  # every recorded robot pose was streamed
        assert min(np.abs(T - s.T_base_tcp).max() for T in tcp) < 1e-9
    assert any(m["child_frame_id"].startswith("plan_") for m in tfs)
    final = {e.wrist: e.X for e in summary.estimates} | {e.fixed: e.Y for e in summary.estimates}
    for name, T in final.items():
        streamed = [fx.transform_matrix(m) for m in tfs if m["child_frame_id"] == name][-1]
        rot, trans = tf.pose_error(streamed, T)
        assert trans < 1e-9 and rot < 1e-9
    assert any(m["child_frame_id"] == "fixed_board" for m in tfs)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_viewer_connected_before_the_session_gets_every_camera_channel(protocol):
    """The stream makes its camera channels before its server starts: a viewer that connects
    first is advertised all of them at once and subscribes to channels the server already knows
    (a channel made while a viewer is connected races the SDK and may refuse its subscription).
    A viewer offering only one of the protocol's names (the SDK's, or the older one Lichtblick
    before 1.22.1 and @foxglove/ws-protocol clients offer) is answered in that name."""
    stream = FoxgloveStream(0, cameras=["wrist", "fixed"])
    client = FoxgloveClient(stream.url, run_for_s=30, subprotocols=(protocol,))
    try:
        assert client.ws.subprotocol == protocol
        client.start()
        topics = [schemas.camera_topic(c, k) for c in ("wrist", "fixed") for k in ("image", "corners", "calibration")]
        deadline = time.monotonic() + 20
        while not all(stream.watched(t) for t in topics) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert all(stream.watched(t) for t in topics), [t for t in topics if not stream.watched(t)]
        advertised = {ch["topic"] for ch in client.channels.values()}
        assert set(topics) | {schemas.TOPIC_TF, schemas.TOPIC_EVENT} <= advertised
    finally:
        stream.close(timeout=1)
        client.join(timeout=10)


def test_a_client_offering_no_foxglove_protocol_is_refused():
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    stream = FoxgloveStream(0, cameras=["wrist"])
    try:
        with pytest.raises(InvalidStatus, match="400"):
            connect(stream.url, subprotocols=["other.v1"], open_timeout=10)
    finally:
        stream.close(timeout=1)
