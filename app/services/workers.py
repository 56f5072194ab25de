"""The workers the queue knows of, and the service's health."""

from __future__ import annotations

from sqlalchemy import select

from app.schemas import WorkerOut
from storage.db import Database
from storage.models import Worker, utcnow


class WorkerService:
    def __init__(self, db: Database, *, alive_s: float) -> None:
        self.db, self.alive_s = db, alive_s

    def alive(self, w) -> bool:
        return w.status != "stopped" and (utcnow() - w.heartbeat_at).total_seconds() <= self.alive_s

    def list(self) -> list[WorkerOut]:
        with self.db.read() as s:
            rows = list(s.scalars(select(Worker).order_by(Worker.started_at)))
        return [WorkerOut.model_validate({**{k: getattr(w, k) for k in WorkerOut.model_fields if k != "alive"},
                                          "alive": self.alive(w)}) for w in rows]

    def health(self) -> dict:
        try:
            with self.db.read_connection() as c:  # Core, not a session: health is polled
                beats = c.execute(select(Worker.status, Worker.heartbeat_at)).all()
        except Exception as exc:  # noqa: BLE001 - health reports, it does not raise
            return {"status": "error", "database": f"unreachable: {type(exc).__name__}", "workers_alive": 0}
        return {"status": "ok", "database": "ok", "backend": self.db.backend, "workers_alive": sum(self.alive(w) for w in beats)}
