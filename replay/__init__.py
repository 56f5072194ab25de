"""Replay of recorded episodes in 3D with viser: the scene and its `.viser` export (``replay.scene``) and viser's
own client page (``replay.client_page``). Imports ``envs`` and viser, nothing of the service."""
