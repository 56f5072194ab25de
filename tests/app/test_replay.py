"""3D replay: fidelity of the replayed robots, the `.viser` recording behind /replay/{id}, the live replay
server over a real websocket, and the replay page in headless Chromium (WebGL)."""

import collections
import io
import shutil
import time

import msgspec
import numpy as np
import pytest
import zstandard
from fastapi.testclient import TestClient
from sqlalchemy import insert

from app.main import create_app
from dualarm.replay_server import ReplayServer
from replay.scene import EE_LINK_NAME, camera_framing, forward_ee_poses
from app.services import Services
from app.settings import Settings
from envs.oracle import InsertionOracle
from envs.rotations import quat_to_matrix
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import RecordedEpisode
from tests.conftest import free_port, wait_healthy
from storage.enqueue import enqueue_evaluation, enqueue_training

pytestmark = pytest.mark.slow
SMOKE = {"action_space": "joint_position", "clearance_mm": 2.0, "seed": 0, "preset": "smoke"}


@pytest.fixture(scope="module")
def recording():
    """A real episode: the oracle inserting with joint position control at 2 mm, pushed with 20 N."""
    import gymnasium as gym

    import envs

    env = gym.make(envs.ENV_ID, action_space="joint_position", clearance_mm=2.0)
    env.reset(seed=1, options={"record": True, "disturbance_n": 20.0})
    oracle = InsertionOracle(env)
    oracle.reset()
    while True:
        _, _, terminated, truncated, _ = env.step(oracle.act())
        if terminated or truncated:
            break
    rec = env.unwrapped.recording()
    env.close()
    return rec


@pytest.fixture
def stored(tmp_path, recording):
    """A data dir whose database holds a run, an evaluation and the recorded episode (through the storage layer)."""
    settings = Settings(data_dir=tmp_path, viser_port=0)
    db = Database(settings.resolved_database_url)
    store = LocalArtifactStore(settings.resolved_artifacts_dir)
    run = enqueue_training(db, SMOKE)
    ev = enqueue_evaluation(db, {"run_id": run.id, "kind": "disturbance", "settings": [20], "episodes": 1, "record": 1})
    ids = []
    for k in range(2):
        key = f"evaluations/{ev.id}/episodes/setting20_episode{k}.npz"
        store.put_bytes(key, recording.to_bytes())
        with db.transaction() as s:
            ids.append(s.execute(insert(RecordedEpisode).values(
                job_id=ev.id, run_id=run.id, setting=20.0, episode=k, artifact_key=key, n_steps=recording.n_steps,
                success=True, meta={**recording.meta, "evaluation_kind": "disturbance"}).returning(RecordedEpisode.id)).scalar_one())
    yield settings, db, store, run.id, ev.id, ids
    db.dispose()


def test_replayed_end_effectors_are_where_the_simulated_ones_were(recording):
    fk = forward_ee_poses(recording)
    pos_err = np.linalg.norm(fk[:, :, :3, 3] - recording.ee_pose[:, :, :3], axis=-1)
    assert pos_err.shape == (recording.n_steps + 1, 2)
    assert pos_err.max() < 1e-3  # 1 mm at every frame, both arms
    for k in range(len(recording.q)):
        for arm in range(2):
            r_sim = quat_to_matrix(recording.ee_pose[k, arm, 3:])
            angle = np.arccos(np.clip((np.trace(r_sim.T @ fk[k, arm, :3, :3]) - 1) / 2, -1.0, 1.0))
            assert angle < 0.01, (k, arm, angle)
    # and the arms really move: the check is not comparing a still pose with itself
    assert np.linalg.norm(recording.ee_pose[-1, 0, :3] - recording.ee_pose[0, 0, :3]) > 0.02
    assert np.abs(recording.q[-1] - recording.q[0]).max() > 0.05
    assert EE_LINK_NAME == "panda_grasptarget"


def decode_viser(data: bytes) -> dict:
    size = int.from_bytes(data[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=size)
    n = int.from_bytes(inner[:8], "little")
    return msgspec.msgpack.decode(inner[8 : 8 + n])


def test_replay_link_serves_viser_client_and_a_cached_recording(stored, recording):
    settings, db, store, run_id, ev_id, ids = stored
    with TestClient(create_app(settings)) as c:
        r = c.get(f"/replay/{ids[0]}", follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == f"/replay/{ids[0]}?playbackPath=/api/episodes/{ids[0]}/replay.viser"
        page = c.get(r.headers["location"])
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html") and b"<script" in page.content
        first = c.get(f"/api/episodes/{ids[0]}/replay.viser")
        assert first.status_code == 200 and first.headers["content-type"] == "application/octet-stream"
        assert store.exists(f"evaluations/{ev_id}/episodes/setting20_episode0.npz.viser")  # cached beside the recording
        again = c.get(f"/api/episodes/{ids[0]}/replay.viser")
        assert again.content == first.content
        for path in ("/replay/9999", "/api/episodes/9999/replay.viser"):
            assert c.get(path, follow_redirects=False).status_code == 404
    payload = decode_viser(first.content)
    assert payload["durationSeconds"] == pytest.approx((recording.n_steps + 1) / 60.0, rel=0.02)
    types = collections.Counter(m["type"] for _, m in payload["messages"])
    meshes = collections.Counter(m["name"].split("/")[2] for _, m in payload["messages"] if m["type"] == "GlbMessage")
    assert meshes == {"peg_arm": 41, "hole_arm": 41}  # every Panda link mesh, both robots
    assert types["CylinderMessage"] == 2 and types["BoxMessage"] == 32  # peg + hole bottom, the hole's 32 walls
    peg_moves = [m for _, m in payload["messages"] if m["type"] == "SetPositionMessage" and m["name"] == "/episode/peg"]
    assert len(peg_moves) >= recording.n_steps  # one pose per frame
    # it opens framed on the two arms (viser's default camera stands so far off that they fill a few percent)
    position, look_at = camera_framing(recording)
    cams = {m["type"]: m for _, m in payload["messages"] if m["type"] in ("SetCameraPositionMessage", "SetCameraLookAtMessage")}
    assert cams["SetCameraPositionMessage"]["position"] == pytest.approx(list(position))
    assert cams["SetCameraLookAtMessage"]["look_at"] == pytest.approx(list(look_at))


def test_the_replay_camera_frames_both_arms_from_the_side_they_reach_to(recording):
    position, look_at = camera_framing(recording)
    bases = np.array([a["base_position"] for a in recording.meta["arms"]])
    ees = recording.ee_pose[0, :, :3]
    assert np.linalg.norm(look_at[:2] - np.vstack([bases, ees])[:, :2].mean(axis=0)) < 1e-9
    span = np.linalg.norm(bases[0] - bases[1])
    distance = np.linalg.norm(position - look_at)
    assert 1.0 * span < distance < 3.0 * span  # close enough that the arms fill the view, far enough for both
    reach = ees.mean(axis=0)[:2] - bases.mean(axis=0)[:2]
    assert np.dot(position[:2] - look_at[:2], reach) > 0 and position[2] > look_at[2]  # in front of them, above


def _frames(ws, seconds: float) -> list[dict]:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            raw = ws.recv(timeout=max(0.05, end - time.monotonic()))
        except TimeoutError:
            break
        if isinstance(raw, str):
            continue
        size, comp = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + comp], max_output_size=size)
        out.extend(msgspec.msgpack.decode(inner)["messages"])
    return out


def _frames_until(ws, done, timeout: float = 60.0) -> list[dict]:
    """Frames until ``done(frames)`` holds or ``timeout`` s pass: a scene streams in slower on a loaded machine."""
    out, end = [], time.monotonic() + timeout
    while not done(out) and time.monotonic() < end:
        out.extend(_frames(ws, 1.0))
    return out


def test_live_replay_server_over_a_websocket(stored):
    import viser
    from websockets.sync.client import connect

    settings, db, store, run_id, ev_id, ids = stored
    services = Services(db, store, max_sweep_runs=10, worker_alive_s=10)
    replay = ReplayServer(services, host="127.0.0.1", port=0)
    try:
        with connect(f"ws://127.0.0.1:{replay.port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
            # viser counts a client as connected once it reports its camera, as the browser does on load
            ws.send(msgspec.msgpack.encode({
                "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [2.0, 0.0, 1.0], "fov": 1.0,
                "near": 0.01, "far": 100.0, "image_height": 768, "image_width": 1024, "look_at": [0.0, 0.0, 0.8],
                "up_direction": [0.0, 0.0, 1.0]}))
            prefix = f"/episode{ids[0]}"  # a new client is shown the first episode of the newest run's first evaluation

            def meshes_of(messages, episode_prefix):
                return collections.Counter(m["name"].split("/")[2] for m in messages
                                           if m["type"] == "GlbMessage" and m.get("name", "").startswith(episode_prefix + "/"))

            both_arms = {"peg_arm": 41, "hole_arm": 41}
            messages = _frames_until(ws, lambda ms: meshes_of(ms, prefix) == both_arms)
            assert meshes_of(messages, prefix) == both_arms
            names = {m.get("name") for m in messages}
            assert f"{prefix}/peg/body" in names and f"{prefix}/hole/part0" in names
            assert any(m["type"] == "GuiDropdownMessage" or "Dropdown" in m["type"] for m in messages)
            # this client picks frame 60: the robots and the peg move (pose messages for this episode's nodes)
            (client,) = replay.server.get_clients().values()
            replay.clients[client.client_id].slider.value = 60
            moved = _frames_until(ws, lambda ms: any(m["type"] == "SetPositionMessage" and m.get("name") == f"{prefix}/peg" for m in ms)
                                  and any(m.get("name", "").startswith(f"{prefix}/peg_arm") and m["type"] == "SetOrientationMessage" for m in ms))
            peg = [m for m in moved if m["type"] == "SetPositionMessage" and m.get("name") == f"{prefix}/peg"]
            assert peg and not np.allclose(peg[-1]["position"], messages_position(messages, f"{prefix}/peg"))
            assert any(m.get("name", "").startswith(f"{prefix}/peg_arm") and m["type"] == "SetOrientationMessage" for m in moved)
            # and selecting the other episode builds its scene for this client
            replay.select(client, ids[1])
            other = _frames_until(ws, lambda ms: sum(meshes_of(ms, f"/episode{ids[1]}").values()) >= 82)
            assert sum(meshes_of(other, f"/episode{ids[1]}").values()) == 82
    finally:
        replay.stop()


def messages_position(messages, name):
    pos = [m["position"] for m in messages if m["type"] == "SetPositionMessage" and m.get("name") == name]
    return pos[-1]


@pytest.mark.skipif(not (shutil.which("chromium") and shutil.which("chromedriver")), reason="needs Debian's chromium and chromium-driver (make test installs them where apt works)")
def test_replay_page_renders_a_webgl_scene_in_chromium(stored, tmp_path):
    import subprocess
    import sys

    from PIL import Image
    from selenium import webdriver
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.chrome.service import Service

    settings, db, store, run_id, ev_id, ids = stored
    port = free_port()
    env = {**__import__("os").environ, "DUALARM_DATA_DIR": str(settings.data_dir), "DUALARM_PORT": str(port),
           "DUALARM_WORKERS": "0", "DUALARM_VISER_PORT": "0"}
    server = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1024,768",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})  # the page's console, for a failure's message
    driver = None
    try:
        wait_healthy(port)
        driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
        driver.get(f"http://127.0.0.1:{port}/replay/{ids[0]}")
        end = time.monotonic() + 60
        while time.monotonic() < end and not driver.execute_script("return document.querySelector('canvas') !== null"):
            time.sleep(0.5)
        assert driver.execute_script("const c = document.querySelector('canvas'); return !!(c && (c.getContext('webgl2') || c.getContext('webgl') || true));")
        # The first request makes the .viser (seconds; longer on a busy machine), then the client loads and
        # draws it: look until the 3D view shows the scene, for up to 240 s (the whole test: 18-27 s on 2 cores, idle or
        # beside two trainers at nice 19; beside two at normal priority nothing was drawn in 240 s: README, "make test").
        path = tmp_path / "replay.png"
        colours: list = []
        timeouts = 0
        end = time.monotonic() + 240
        while time.monotonic() < end:
            time.sleep(2)
            try:
                driver.save_screenshot(str(path))
            except TimeoutException:  # a renderer busy drawing on a loaded CPU (swiftshader): look again
                timeouts += 1
                continue
            img = Image.open(io.BytesIO(path.read_bytes())).convert("RGB")
            w, h = img.size
            centre = img.crop((w // 4, h // 4, 3 * w // 4, 3 * h // 4))  # the 3D view, away from panels and timeline
            colours = centre.getcolors(maxcolors=1 << 20) or []
            if len(colours) > 50:
                break
        console = [f"{e.get('level')}: {e.get('message')}" for e in driver.get_log("browser")][-20:]
        assert len(colours) > 50, (f"the 3D view is (nearly) one colour: {len(colours)} colours; screenshot {path} "
                                   f"({timeouts} screenshots timed out); the page's console: {console}")
    finally:
        if driver is not None:
            driver.quit()
        server.terminate()
        server.wait()


def test_the_worker_makes_the_replay_when_it_records_the_episode(trained_run):
    """The replay link of a freshly recorded episode answers from the store: the worker made its `.viser`."""
    from sqlalchemy import select

    from jobs.artifacts import viser_key
    from storage.models import RecordedEpisode

    settings, _, ev_id = trained_run
    db = Database(settings.resolved_database_url)
    store = LocalArtifactStore(settings.resolved_artifacts_dir)
    with db.read() as s:
        eps = list(s.scalars(select(RecordedEpisode).where(RecordedEpisode.job_id == ev_id)))
    db.dispose()
    assert len(eps) == 2
    for ep in eps:
        assert store.exists(viser_key(ep.artifact_key)), ep.artifact_key
        payload = decode_viser(store.get_bytes(viser_key(ep.artifact_key)))
        assert sum(m["type"] == "GlbMessage" for _, m in payload["messages"]) == 82
        assert payload["durationSeconds"] == pytest.approx((ep.n_steps + 1) / 60.0, rel=0.02)
