"""Recorded episodes: ``/api/runs/{id}/episodes``, ``/api/episodes/{id}``, its `.viser` recording and its 3D page."""

from fastapi import APIRouter, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse

from app.deps import READ, JobId, Svc
from app.errors import responses
from app.schemas import EpisodeOut
from replay.client_page import viser_client_html

router = APIRouter(tags=["episodes"])


@router.get("/api/runs/{run_id}/episodes", response_model=list[EpisodeOut], dependencies=READ, responses=responses(401, 404))
def list_episodes(run_id: JobId, svc: Svc):
    return svc.episodes.list(run_id)


@router.get("/api/episodes/{episode_id}", response_model=EpisodeOut, dependencies=READ, responses=responses(401, 404))
def get_episode(episode_id: JobId, svc: Svc):
    return svc.episodes.with_trajectory(episode_id)


@router.get("/api/episodes/{episode_id}/replay.viser", dependencies=READ, responses={
    200: {"content": {"application/octet-stream": {}}, "description": "a viser recording"}, **responses(401, 404)})
def episode_viser(episode_id: JobId, svc: Svc):
    return Response(svc.episodes.viser(episode_id), media_type="application/octet-stream",
                    headers={"Cache-Control": "private, max-age=3600"})


@router.get("/replay/{episode_id}", dependencies=READ, responses={
    200: {"content": {"text/html": {}}, "description": "viser's client page"},
    307: {"description": "to the same page with its playbackPath"}, **responses(401, 404)})
def replay_page(episode_id: JobId, request: Request, svc: Svc):
    """viser's own client playing the episode's recording (no live replay server needed)."""
    svc.episodes.row(episode_id)  # 404 for an unknown episode
    if "playbackPath" not in request.query_params:
        return RedirectResponse(f"/replay/{episode_id}?playbackPath=/api/episodes/{episode_id}/replay.viser", status_code=307)
    return HTMLResponse(viser_client_html())
