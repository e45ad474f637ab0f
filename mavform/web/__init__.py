"""``mavform web``: the fleet's live map and run replays in the browser (docs/supervision.md).

:mod:`mavform.web.view` maps bus payloads to the page's frames (pure),
:mod:`mavform.web.replay` reads a run directory into the same frames, and
:mod:`mavform.web.server` serves the page (``static/``), pushes frames over a
websocket and relays operator commands (starlette on uvicorn).
"""
