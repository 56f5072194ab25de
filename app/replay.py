"""3D replay of recorded episodes with viser: the scene, the `.viser` export behind /replay/{id}, and the live
replay server (`dualarm replay`, started by `dualarm serve` on DUALARM_VISER_PORT).

The scene: both Pandas with their real meshes (pybullet_data's panda.urdf, loaded with a filename handler:
yourdfpy's default handler drops the `meshes` folder of its `package://meshes/...` paths and every mesh
fails silently), each under a frame at its recorded base pose; the peg and the hole built from the same
geometry as the simulation (`envs.assets.hole_shapes`); a grid for the floor; an arrow for the
disturbance force while it acts. Never imports torch.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pybullet_data
import yourdfpy

from app.supervision import PortInUse
from envs.assets import PegHoleGeometry, hole_shapes
from envs.recording import EpisodeRecording
from envs.rotations import quat_to_matrix

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
EE_LINK_NAME = "panda_grasptarget"  # the env's end-effector link (EE_LINK)
FINGER_OPENING_M = 0.02  # cosmetic: the fingers do not take part in the task
PEG_COLOR, HOLE_COLOR = (242, 140, 26), (51, 102, 230)


def load_panda() -> yourdfpy.URDF:
    """One Panda model (a new object per robot: ``update_cfg`` mutates it)."""
    root = PANDA_URDF.parent

    def handler(fname: str) -> str:
        return str(root / fname.removeprefix("package://"))

    return yourdfpy.URDF.load(str(PANDA_URDF), filename_handler=handler, load_meshes=True, build_collision_scene_graph=False)


def xyzw_to_wxyz(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[3], q[0], q[1], q[2]])


def arm_cfg(q7) -> np.ndarray:
    """The 8 actuated joints of panda.urdf (7 arm joints, finger 1; finger 2 mimics it)."""
    return np.concatenate([np.asarray(q7, dtype=np.float64), [FINGER_OPENING_M]])


def forward_ee_poses(recording: EpisodeRecording, robots: list[yourdfpy.URDF] | None = None) -> np.ndarray:
    """(T+1, 2, 4, 4) world poses of each arm's end-effector link, by yourdfpy forward kinematics at the recorded
    joint positions and the recorded base poses: where the replayed robots put their end-effectors."""
    robots = robots or [load_panda(), load_panda()]
    out = np.zeros((len(recording.q), 2, 4, 4))
    for arm, meta in enumerate(recording.meta["arms"]):
        base = np.eye(4)
        base[:3, :3] = quat_to_matrix(meta["base_quat"])
        base[:3, 3] = meta["base_position"]
        for k, q in enumerate(recording.q[:, arm]):
            robots[arm].update_cfg(arm_cfg(q))
            out[k, arm] = base @ robots[arm].get_transform(EE_LINK_NAME, robots[arm].base_link)
    return out


class EpisodeScene:
    """One episode's objects in a viser scene (``target``: a ViserServer or one ClientHandle), moved per frame."""

    def __init__(self, target, recording: EpisodeRecording, prefix: str = "/episode") -> None:
        from viser.extras import ViserUrdf

        self.target = target
        self.rec = recording
        self.prefix = prefix
        scene = target.scene
        self.floor = scene.add_grid(f"{prefix}/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5, position=(0.0, 0.0, 0.0))
        self.arm_frames, self.urdfs = [], []
        for arm, meta in enumerate(recording.meta["arms"]):
            name = f"{prefix}/{meta['tool']}_arm"
            frame = scene.add_frame(name, show_axes=False, position=tuple(meta["base_position"]), wxyz=tuple(xyzw_to_wxyz(meta["base_quat"])))
            self.arm_frames.append(frame)
            self.urdfs.append(ViserUrdf(target, load_panda(), root_node_name=name))
        geometry = PegHoleGeometry(**recording.meta["geometry"])
        self.peg = scene.add_frame(f"{prefix}/peg", show_axes=False)
        scene.add_cylinder(f"{prefix}/peg/body", radius=geometry.peg_radius_m, height=geometry.peg_length_m, color=PEG_COLOR,
                           position=(0.0, 0.0, geometry.peg_length_m / 2))
        self.hole = scene.add_frame(f"{prefix}/hole", show_axes=False)
        for i, sh in enumerate(hole_shapes(geometry)):
            half = sh.yaw / 2
            wxyz = (np.cos(half), 0.0, 0.0, np.sin(half))
            if sh.kind == "cylinder":
                scene.add_cylinder(f"{prefix}/hole/part{i}", radius=sh.size[0], height=sh.size[1], color=HOLE_COLOR, position=sh.xyz, wxyz=wxyz)
            else:
                scene.add_box(f"{prefix}/hole/part{i}", color=HOLE_COLOR, dimensions=sh.size, position=sh.xyz, wxyz=wxyz)
        force = np.asarray(recording.meta.get("disturbance_force_n") or [0.0, 0.0, 0.0], dtype=np.float64)
        self.force = force
        self.arrow = None
        if np.linalg.norm(force) > 0:
            # 1 cm per N, from the peg's end-effector, shown while the force acts
            tip = force / 100.0
            self.arrow = scene.add_arrows(f"{prefix}/peg_arm_force", points=np.array([[[0.0, 0.0, 0.0], tip]]),
                                          colors=(220, 30, 30), shaft_radius=0.004, head_radius=0.01, head_length=0.02, visible=False)
        self.show(0)

    @property
    def n_frames(self) -> int:
        return len(self.rec.q)

    def show(self, k: int) -> None:
        k = int(np.clip(k, 0, self.n_frames - 1))
        r = self.rec
        with self.target.atomic():
            for arm, urdf in enumerate(self.urdfs):
                urdf.update_cfg(arm_cfg(r.q[k, arm]))
            self.peg.position, self.peg.wxyz = tuple(r.peg_pose[k, :3]), tuple(xyzw_to_wxyz(r.peg_pose[k, 3:]))
            self.hole.position, self.hole.wxyz = tuple(r.hole_pose[k, :3]), tuple(xyzw_to_wxyz(r.hole_pose[k, 3:]))
            if self.arrow is not None:
                active = bool(r.disturbance_active[k - 1]) if 0 < k <= r.n_steps else False
                self.arrow.position = tuple(r.ee_pose[k, 0, :3])
                self.arrow.visible = active

    def remove(self) -> None:
        """Take the episode out of the scene (removing a frame removes what hangs under it)."""
        for handle in (self.floor, *self.arm_frames, self.peg, self.hole, self.arrow):
            if handle is not None:
                handle.remove()


_EXPORT_LOCK = threading.Lock()


def export_viser(recording: EpisodeRecording) -> bytes:
    """The episode as a `.viser` recording (the scene, then one frame per policy step at the simulated rate),
    playable by viser's client alone (``index.html?playbackPath=...``)."""
    import viser

    with _EXPORT_LOCK:  # one temporary server at a time
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            ser = server.get_scene_serializer()
            scene = EpisodeScene(server, recording)
            dt = float(recording.meta.get("policy_dt_s", 1.0 / 60.0))
            for k in range(1, scene.n_frames):
                ser.insert_sleep(dt)
                scene.show(k)
            ser.insert_sleep(dt)
            return ser.serialize()
        finally:
            server.stop()


# --- the live replay server ------------------------------------------------------------------------


@dataclasses.dataclass
class _ClientState:
    scene: EpisodeScene | None = None
    playing: bool = False
    speed: float = 1.0
    frame: int = 0


class ReplayServer:
    """A viser server where each browser picks run -> evaluation -> episode and plays it (per client)."""

    def __init__(self, services, host: str = "127.0.0.1", port: int = 8080) -> None:
        import viser

        self.services = services
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if port != 0 and self.server.get_port() != port:
            # viser moves to the next free port when the one asked for is taken: the URLs the service prints and
            # links would then be wrong. Refuse instead.
            taken = self.server.get_port()
            self.server.stop()
            raise PortInUse(f"port {port} on {host} is taken (viser would have moved to {taken}); free it or choose "
                            "another with DUALARM_VISER_PORT (0: no live replay server)")
        self.clients: dict[int, _ClientState] = {}
        self._stop = threading.Event()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self.clients.pop(c.client_id, None))
        self._player = threading.Thread(target=self._play_loop, daemon=True, name="replay-player")
        self._player.start()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def _on_connect(self, client) -> None:
        state = self.clients.setdefault(client.client_id, _ClientState())
        gui = client.gui
        from app.services import run_name

        runs, _ = self.services.list_runs(sort="-id", limit=200)
        run_options = [f"{r.id}: {run_name(r)}" for r in runs] or ["(no runs)"]
        run_dd = gui.add_dropdown("run", options=run_options)
        eval_dd = gui.add_dropdown("evaluation", options=["(none)"])
        ep_dd = gui.add_dropdown("episode", options=["(none)"])
        slider = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
        play = gui.add_checkbox("play", initial_value=False)
        speed = gui.add_slider("speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        info = gui.add_markdown("Pick a run, an evaluation and an episode.")

        def on_run(_=None):
            run_id = _leading_id(run_dd.value)
            evals = self.services.list_evaluations(run_id) if run_id else []
            eval_dd.options = [f"{e.id}: {e.config['kind']}" for e in evals] or ["(none)"]
            on_eval()

        def on_eval(_=None):
            ev_id = _leading_id(eval_dd.value)
            run_id = _leading_id(run_dd.value)
            eps = [e for e in self.services.list_episodes(run_id) if e.job_id == ev_id] if run_id and ev_id else []
            ep_dd.options = [f"{e.id}: setting {e.setting:g}, episode {e.episode}" for e in eps] or ["(none)"]
            on_episode()

        def on_episode(_=None):
            ep_id = _leading_id(ep_dd.value)
            if ep_id is None:
                return
            self.select(client, ep_id)
            slider.max = max(1, state.scene.n_frames - 1)
            slider.value = 0

        def on_frame(_=None):
            if state.scene is not None:
                state.frame = int(slider.value)
                state.scene.show(state.frame)
                self._describe(state, info)

        run_dd.on_update(on_run)
        eval_dd.on_update(on_eval)
        ep_dd.on_update(on_episode)
        slider.on_update(on_frame)
        play.on_update(lambda _: setattr(state, "playing", bool(play.value)))
        speed.on_update(lambda _: setattr(state, "speed", float(speed.value)))
        state.slider = slider
        on_run()

    def select(self, client, episode_id: int) -> EpisodeScene:
        """Show ``episode_id`` to this client (replacing what it showed)."""
        state = self.clients.setdefault(client.client_id, _ClientState())
        if state.scene is not None and getattr(state, "episode", None) is not None and state.episode.id == episode_id:
            return state.scene  # already shown (a dropdown re-fires when its options change)
        ep, data = self.services.get_episode(episode_id)
        recording = EpisodeRecording.from_bytes(data)
        if state.scene is not None:
            state.scene.remove()
        state.scene = EpisodeScene(client, recording, prefix=f"/episode{episode_id}")
        state.episode = ep
        state.frame = 0
        return state.scene

    def _describe(self, state, info) -> None:
        ep, rec, k = state.episode, state.scene.rec, state.frame
        dt = rec.meta.get("policy_dt_s", 1 / 60)
        success = bool(rec.success[k - 1]) if k > 0 else False
        info.content = (
            f"**step** {k} / {rec.n_steps} · **time** {k * dt:.2f} s · **inserted now** {'yes' if success else 'no'}\n\n"
            f"setting {ep.setting:g} ({ep.meta.get('evaluation_kind', '')}), profile {rec.meta['config']['controller_profile']}, "
            f"outcome: {'inserted' if ep.success else 'not inserted'}"
        )

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(1 / 30)
            now, elapsed = time.monotonic(), time.monotonic() - last
            last = now
            for state in list(self.clients.values()):
                if not state.playing or state.scene is None or not hasattr(state, "slider"):
                    continue
                dt = state.scene.rec.meta.get("policy_dt_s", 1 / 60)
                state.advance = getattr(state, "advance", 0.0) + elapsed * state.speed / dt
                steps, state.advance = int(state.advance), state.advance - int(state.advance)
                if steps:
                    nxt = state.frame + steps
                    state.slider.value = nxt if nxt < state.scene.n_frames else 0

    def stop(self) -> None:
        self._stop.set()
        self.server.stop()


def _leading_id(label: str | None) -> int | None:
    head = (label or "").split(":", 1)[0]
    return int(head) if head.isdigit() else None
