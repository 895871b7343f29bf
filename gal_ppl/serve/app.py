"""The web application of ``gal serve``: a Starlette app over one :class:`TeachingSession`.

Routes (JSON in and out unless said otherwise; errors are ``{"error": message}`` with a 4xx
status, never a traceback)::

    GET  /                          the page (static/index.html); /static/* its script and style
    GET  /api/state                 model summary, scenes, lessons so far, limits
    GET  /api/scene/{id}            objects with a click point and ground truth where known
    GET  /api/scene/{id}/image.png  the picture (?highlight=s0,s2 outlines those in green)
    GET  /api/scene/{id}/labels.png label map: red channel = 1 + object index
    POST /api/look      {sentence, scene}              beam, derivation, selection, classifiers
    POST /api/teach     {sentence, scene, objects}     a lesson, and what it changed
    POST /api/ask       {sentence, scene, pool?, score?}  the most informative question (in pool other scenes too)
    POST /api/answer    {sentence, scene, object, answer: bool}
    POST /api/undo | /api/reset | /api/save {name}
    POST /api/compare   {sentence, scene, objects?, specs?, samples?}
    POST /api/strategy_panel {num_objects?, pointed?, seed?, specs?}  exact (both methods) vs MC-SAT
    POST /api/upload    multipart: cloud=<.pcd/.ply> | color=<.png> + depth=<.png> [fx fy cx cy depth_scale]

Every request passes :class:`~gal_ppl.serve.guard.Guard` first (allowed host names, same-origin
browser requests only, JSON content type, upload token, body limits counted as the body
arrives); every JSON body is validated against its route's schema in
:mod:`gal_ppl.serve.schemas` (strict types, no unknown fields). Scene ids are looked up in the
session (never used as paths); a saved model's name must be a bare name; uploads are bounded
by ``max_upload_bytes`` (``Content-Length`` required, and counted anyway) and written under
the server's upload folder with names the server chooses.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from gal_ppl.errors import GalError
from gal_ppl.serve import schemas as S
from gal_ppl.serve.guard import LOOPBACK_NAMES, BodyTooLarge, Guard, new_token
from gal_ppl.serve.pictures import click_points, label_png, scene_png
from gal_ppl.serve.schemas import parse_body, validate
from gal_ppl.serve.session import NotFound, RequestError, TeachingSession
from gal_ppl.serve.strategy_panel import strategy_panel as panel
from gal_ppl.serve.uploads import save_upload

__all__ = ["MAX_JSON_BYTES", "MAX_UPLOAD_BYTES", "STATIC", "create_app"]

STATIC = Path(__file__).parent / "static"
MAX_UPLOAD_BYTES = 32 * 1024 * 1024
MAX_JSON_BYTES = 64 * 1024   # the same as gal_ppl.serve.schemas.MAX_JSON_BYTES
log = logging.getLogger("gal.serve")


def _error(status: int, message: str) -> Response:
    # ASCII-escaped, so a message quoting odd input (a lone surrogate) always encodes
    return Response(json.dumps({"error": message}, ensure_ascii=True), status_code=status,
                    media_type="application/json")


async def _json_body(request: Request, schema: Any) -> Any:
    """The body as a ``schema`` instance: read chunk by chunk, cut off with 413 at
    ``MAX_JSON_BYTES`` (never buffered whole first), then :func:`~gal_ppl.serve.schemas.parse_body`
    and :func:`~gal_ppl.serve.schemas.validate`."""

    chunks, seen = [], 0
    async for chunk in request.stream():
        seen += len(chunk)
        if seen > MAX_JSON_BYTES:
            raise BodyTooLarge(MAX_JSON_BYTES)
        chunks.append(chunk)
    return validate(schema, parse_body(b"".join(chunks)))


def create_app(session: TeachingSession, *, max_upload_bytes: int = MAX_UPLOAD_BYTES,  # noqa: C901  one nested handler per route over the session
               upload_dir: str | Path | None = None, hosts: Iterable[tuple[str, int | None]] | None = None,
               token: str | None = None) -> Any:
    """The app serving ``session``; uploads go under ``upload_dir`` (default: a folder
    ``uploads`` beside the session's models folder).

    ``hosts``: the ``(name, port)`` pairs served (:func:`gal_ppl.serve.guard.allowed_hosts`;
    default: the loopback names on any port); ``token``: the upload token (default: a fresh
    one, given to the page by ``/api/state``). The whole app sits behind
    :class:`~gal_ppl.serve.guard.Guard`."""

    uploads = Path(upload_dir) if upload_dir is not None else session.models_dir.parent / "uploads"
    token = token or new_token()
    hosts = list(hosts) if hosts is not None else [(n, None) for n in LOOPBACK_NAMES]

    async def call(fn, *args):
        return JSONResponse(await run_in_threadpool(fn, *args))

    async def index(request: Request):
        return FileResponse(STATIC / "index.html", media_type="text/html")

    async def state(request: Request):
        def f():
            with session.lock:
                m = session.model
                return {"source": session.source, "scenes": session.scene_list(), "lessons": session.lessons(),
                        "classifiers": list(m.bank.names), "inference": session.inference,
                        "words": sorted(m.parser.known_words()), "taught_words": sorted(session.taught_words),
                        "max_upload_bytes": max_upload_bytes, "models_dir": str(session.models_dir),
                        "upload_token": token}
        return await call(f)

    def _scene_info(sid: str) -> dict[str, Any]:
        scene = session.scene(sid)
        pts = click_points(scene)
        return {"id": scene.id, "objects": [{"id": o.id, "point": pts.get(o.id),
                                             "truth": dict(o.attributes)} for o in scene.objects]}

    async def scene(request: Request):
        return await call(_scene_info, request.path_params["sid"])

    async def image(request: Request):
        hl = [h for h in request.query_params.get("highlight", "").split(",") if h][:256]
        png = await run_in_threadpool(lambda: scene_png(session.scene(request.path_params["sid"]), hl))
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def labels(request: Request):
        png = await run_in_threadpool(lambda: label_png(session.scene(request.path_params["sid"])))
        return Response(png, media_type="image/png")

    async def look(request: Request):
        d = await _json_body(request, S.LookRequest)
        return await call(session.look, d.sentence, d.scene)

    async def teach(request: Request):
        d = await _json_body(request, S.TeachRequest)
        return await call(session.teach, d.sentence, d.scene, list(d.objects))

    async def ask(request: Request):
        d = await _json_body(request, S.AskRequest)
        return await call(session.ask, d.sentence, d.scene, d.pool, d.score)

    async def answer(request: Request):
        d = await _json_body(request, S.AnswerRequest)
        return await call(session.answer, d.sentence, d.scene, d.object, d.answer)

    async def undo(request: Request):
        await _json_body(request, S.EmptyRequest)
        return await call(session.undo)

    async def reset(request: Request):
        await _json_body(request, S.EmptyRequest)
        return await call(session.reset)

    async def save(request: Request):
        d = await _json_body(request, S.SaveRequest)
        return await call(session.save, d.name)

    async def compare(request: Request):
        d = await _json_body(request, S.CompareRequest)
        return await call(lambda: session.compare(d.sentence, d.scene, list(d.objects) if d.objects else None,
                                                  specs=list(d.specs), sample_counts=list(d.samples)))

    # --- strategy panel (issue 22, item 6) ---
    async def strategy_panel(request: Request):
        d = await _json_body(request, S.StrategyPanelRequest)
        if d.pointed > d.num_objects:
            raise RequestError(f"pointed: {d.pointed} pointed-at objects in a scene of {d.num_objects}")
        return await call(panel, d.num_objects, d.pointed, d.seed, list(d.specs))
    # --- end strategy panel ---

    async def upload(request: Request):
        length = request.headers.get("content-length")
        if length is None:
            return _error(411, "uploads need a Content-Length header")
        try:
            n = int(length)
        except ValueError:
            return _error(400, "bad Content-Length header")
        if n > max_upload_bytes:
            return _error(413, f"upload of {n} bytes is over the limit of {max_upload_bytes} bytes")
        try:
            form = await request.form(max_files=3, max_fields=8, max_part_size=64 * 1024)
        except BodyTooLarge:  # counted by the guard's receive: the declared length was a lie
            raise
        except Exception as exc:  # malformed multipart
            raise RequestError(f"could not read the upload form: {exc}") from None
        try:
            parts, fields = {}, {}
            for key, value in form.multi_items():
                if isinstance(value, str):
                    if key in fields:
                        raise RequestError(f"field {key!r} given twice")
                    fields[key] = value
                elif key in ("cloud", "color", "depth") and key not in parts:
                    parts[key] = (getattr(value, "filename", key) or key, await value.read())
                else:
                    raise RequestError(f"unexpected file field {key[:40]!r}: upload a .pcd/.ply cloud, "
                                       "or a colour PNG and a depth PNG")
        finally:
            await form.close()
        S.validate(S.UploadFields, fields)
        if sum(len(b) for _, b in parts.values()) > max_upload_bytes:
            return _error(413, f"upload is over the limit of {max_upload_bytes} bytes")
        scene = await run_in_threadpool(save_upload, session, uploads, parts, fields)
        session.add_scene(scene)
        return await call(_scene_info, scene.id)

    async def too_large(request: Request, exc: BodyTooLarge):
        return _error(413, str(exc))

    async def not_found(request: Request, exc: Exception):
        if request.url.path.startswith("/api/") or request.url.path.startswith("/static/"):
            return _error(404, f"no such address: {request.url.path}")
        return _error(404, "not found")

    async def http_error(request: Request, exc: HTTPException):
        return _error(exc.status_code, str(exc.detail))

    async def bad_request(request: Request, exc: Exception):
        status = 404 if isinstance(exc, NotFound) else 400
        return _error(status, str(exc))

    async def internal(request: Request, exc: Exception):
        log.exception("internal error on %s", request.url.path)
        return _error(500, f"internal error ({type(exc).__name__}): {exc}")

    routes = [
        Route("/", index),
        Route("/api/state", state),
        Route("/api/scene/{sid}", scene),
        Route("/api/scene/{sid}/image.png", image),
        Route("/api/scene/{sid}/labels.png", labels),
        Route("/api/look", look, methods=["POST"]),
        Route("/api/teach", teach, methods=["POST"]),
        Route("/api/ask", ask, methods=["POST"]),
        Route("/api/answer", answer, methods=["POST"]),
        Route("/api/undo", undo, methods=["POST"]),
        Route("/api/reset", reset, methods=["POST"]),
        Route("/api/save", save, methods=["POST"]),
        Route("/api/compare", compare, methods=["POST"]),
        Route("/api/strategy_panel", strategy_panel, methods=["POST"]),   # strategy panel (issue 22)
        Route("/api/upload", upload, methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
    ]
    handlers = {404: not_found, HTTPException: http_error, GalError: bad_request, BodyTooLarge: too_large,
                Exception: internal}
    app = Starlette(routes=routes, exception_handlers=handlers)
    return Guard(app, hosts=hosts, token=token, upload_routes={"/api/upload"},
                 max_json_bytes=MAX_JSON_BYTES, max_upload_bytes=max_upload_bytes)
