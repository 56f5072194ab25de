"""The live replay server (`dualarm replay`, started by `dualarm serve` on DUALARM_VISER_PORT): a viser server
whose page lets one pick a run, an evaluation and an episode, and play it. A client of the services (it reads
runs and episodes through them); the scene itself is ``replay.scene``.
"""

from __future__ import annotations

import dataclasses
import threading
import time

from dualarm.supervision import PortInUse
from envs.recording import EpisodeRecording
from jobs.config import run_name
from replay.scene import EpisodeScene, camera_framing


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

        runs, _ = self.services.runs.list(sort="-id", limit=200)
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
            evals = self.services.evaluations.list(run_id) if run_id else []
            eval_dd.options = [f"{e.id}: {e.config['kind']}" for e in evals] or ["(none)"]
            on_eval()

        def on_eval(_=None):
            ev_id = _leading_id(eval_dd.value)
            run_id = _leading_id(run_dd.value)
            eps = [e for e in self.services.episodes.list(run_id) if e.evaluation_id == ev_id] if run_id and ev_id else []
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
        ep, data = self.services.episodes.recording(episode_id)
        recording = EpisodeRecording.from_bytes(data)
        if state.scene is not None:
            state.scene.remove()
        state.scene = EpisodeScene(client, recording, prefix=f"/episode{episode_id}")
        state.episode = ep
        state.frame = 0
        position, look_at = camera_framing(recording)  # framed on the two arms, as the exported replay opens
        client.camera.position, client.camera.look_at = tuple(position), tuple(look_at)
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
