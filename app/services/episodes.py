"""Recorded episodes: the list of a run's, one with its trajectory, its recording and its `.viser` export."""

from __future__ import annotations

import threading

from sqlalchemy import select

from app.schemas import EpisodeOut
from app.services.errors import NotFound
from app.services.runs import Jobs
from envs.recording import EpisodeRecording
from jobs.artifacts import viser_key
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import RecordedEpisode


def episode_out(ep: RecordedEpisode, trajectory: dict | None = None) -> EpisodeOut:
    return EpisodeOut(
        id=ep.id, evaluation_id=ep.job_id, run_id=ep.run_id, setting=ep.setting, episode=ep.episode, n_steps=ep.n_steps,
        success=ep.success, meta=ep.meta, created_at=ep.created_at, replay_url=f"/replay/{ep.id}", trajectory=trajectory,
    )


class EpisodeService:
    def __init__(self, db: Database, store: LocalArtifactStore, jobs: Jobs) -> None:
        self.db, self.store, self.jobs = db, store, jobs
        self._viser_lock = threading.Lock()

    def list(self, run_id: int) -> list[EpisodeOut]:
        self.jobs.get(run_id, "train")
        with self.db.read() as s:
            rows = list(s.scalars(select(RecordedEpisode).where(RecordedEpisode.run_id == run_id).order_by(RecordedEpisode.id)))
        return [episode_out(e) for e in rows]

    def row(self, episode_id: int) -> RecordedEpisode:
        with self.db.read() as s:
            ep = s.get(RecordedEpisode, episode_id)
        if ep is None:
            raise NotFound(f"no episode with id {episode_id}")
        return ep

    def recording(self, episode_id: int) -> tuple[RecordedEpisode, bytes]:
        ep = self.row(episode_id)
        if not self.store.exists(ep.artifact_key):
            raise NotFound(f"episode {episode_id}'s recording is missing from the artifact store")
        return ep, self.store.get_bytes(ep.artifact_key)

    def with_trajectory(self, episode_id: int) -> EpisodeOut:
        """The episode and its whole recording, with each frame's goal distance (derived) added."""
        ep, data = self.recording(episode_id)
        recording = EpisodeRecording.from_bytes(data)
        trajectory = recording.to_dict()
        trajectory["goal_distance_mm"] = [round(float(d), 3) for d in recording.goal_distance_mm()]
        return episode_out(ep, trajectory)

    def viser(self, episode_id: int) -> bytes:
        """The episode's `.viser` recording: made on the first request, then kept in the artifact store."""
        ep = self.row(episode_id)
        key = viser_key(ep.artifact_key)  # the worker makes it when it records the episode; older ones are made here
        if self.store.exists(key):
            return self.store.get_bytes(key)
        with self._viser_lock:
            if self.store.exists(key):
                return self.store.get_bytes(key)
            from replay.scene import export_viser  # viser and the meshes load on the first replay only

            _, data = self.recording(ep.id)
            return self._put(key, export_viser(EpisodeRecording.from_bytes(data)))

    def _put(self, key: str, data: bytes) -> bytes:
        self.store.put_bytes(key, data)
        return data
