"""The 3D scene of a recorded episode in viser, and its `.viser` export (what /replay/{id} plays).

The scene: both Pandas with their real meshes (pybullet_data's panda.urdf, loaded with a filename handler:
yourdfpy's default handler drops the `meshes` folder of its `package://meshes/...` paths and every mesh
fails silently), each under a frame at its recorded base pose; the peg and the hole built from the same
geometry as the simulation (`envs.assets.hole_shapes`); a grid for the floor; an arrow for the
disturbance force while it acts. Imports ``envs`` and viser only (never torch, never the service): the live
replay server (``dualarm.replay_server``) and the API's export both build on it.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pybullet_data
import yourdfpy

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


def camera_framing(recording: EpisodeRecording) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at point) that frame both arms: the look-at point is the middle of the two bases
    and the two end-effectors at the start; the camera stands in front of the arms (on the side their
    end-effectors reach to from the bases), back and up by a multiple of the scene's span."""
    bases = np.array([arm["base_position"] for arm in recording.meta["arms"]], dtype=np.float64)
    ees = np.asarray(recording.ee_pose[0, :, :3], dtype=np.float64)
    points = np.vstack([bases, ees])
    look_at = points.mean(axis=0)
    span = max(float(np.max(np.linalg.norm(points[:, None] - points[None], axis=-1))), 0.5)
    front = ees.mean(axis=0) - bases.mean(axis=0)
    front[2] = 0.0
    if np.linalg.norm(front) < 1e-6:  # no horizontal reach: look across the line between the bases
        front = np.cross([0.0, 0.0, 1.0], bases[1] - bases[0])
    front /= np.linalg.norm(front)
    return look_at + 1.3 * span * front + np.array([0.0, 0.0, 0.7 * span]), look_at


_EXPORT_LOCK = threading.Lock()


def export_viser(recording: EpisodeRecording) -> bytes:
    """The episode as a `.viser` recording (the scene, then one frame per policy step at the simulated rate),
    playable by viser's client alone (``index.html?playbackPath=...``)."""
    import viser

    with _EXPORT_LOCK:  # one temporary server at a time
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            position, look_at = camera_framing(recording)  # the replay opens framed on the two arms
            server.initial_camera.position = tuple(position)
            server.initial_camera.look_at = tuple(look_at)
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
