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
    POST /api/ask       {sentence, scene}              the most informative question
    POST /api/answer    {sentence, scene, object, answer: bool}
    POST /api/undo | /api/reset | /api/save {name}
    POST /api/compare   {sentence, scene, objects?, specs?, samples?}
    POST /api/upload    multipart: cloud=<.pcd/.ply> | color=<.png> + depth=<.png> [fx fy cx cy depth_scale]

Scene ids are looked up in the session (never used as paths); a saved model's name must be a
bare name; uploads are bounded by ``max_upload_bytes`` (``Content-Length`` required) and
written under the server's upload folder with names the server chooses.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from gal_ppl.errors import GalError
from gal_ppl.serve.session import NotFound, RequestError, TeachingSession

__all__ = ["create_app", "STATIC", "MAX_UPLOAD_BYTES", "MAX_JSON_BYTES"]

STATIC = Path(__file__).parent / "static"
MAX_UPLOAD_BYTES = 32 * 1024 * 1024
MAX_JSON_BYTES = 64 * 1024
log = logging.getLogger("gal.serve")


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


async def _json_body(request: Request) -> dict[str, Any]:
    body = await request.body()
    if len(body) > MAX_JSON_BYTES:
        raise RequestError(f"request body over {MAX_JSON_BYTES // 1024} KiB")
    try:
        data = json.loads(body or b"{}")
    except ValueError as exc:
        raise RequestError(f"the request body is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RequestError("the request body should be a JSON object")
    return data


def create_app(session: TeachingSession, *, max_upload_bytes: int = MAX_UPLOAD_BYTES,
               upload_dir: str | Path | None = None) -> Starlette:
    """The app serving ``session``; uploads go under ``upload_dir`` (default: a folder
    ``uploads`` beside the session's models folder)."""
    from starlette.concurrency import run_in_threadpool

    uploads = Path(upload_dir) if upload_dir is not None else session.models_dir.parent / "uploads"

    async def call(fn, *args):
        return JSONResponse(await run_in_threadpool(fn, *args))

    async def index(request: Request):
        return FileResponse(STATIC / "index.html", media_type="text/html")

    async def state(request: Request):
        def f():
            m = session.model
            return {"source": session.source, "scenes": session.scene_list(), "lessons": session.lessons(),
                    "classifiers": list(m.bank.names), "inference": session.inference,
                    "words": sorted(m.parser.known_words()), "taught_words": sorted(session.taught_words),
                    "max_upload_bytes": max_upload_bytes, "models_dir": str(session.models_dir)}
        return await call(f)

    def _scene_info(sid: str) -> dict[str, Any]:
        from gal_ppl.serve.pictures import click_points

        scene = session.scene(sid)
        pts = click_points(scene)
        return {"id": scene.id, "objects": [{"id": o.id, "point": pts.get(o.id),
                                             "truth": dict(o.attributes)} for o in scene.objects]}

    async def scene(request: Request):
        return await call(_scene_info, request.path_params["sid"])

    async def image(request: Request):
        from gal_ppl.serve.pictures import scene_png

        hl = [h for h in request.query_params.get("highlight", "").split(",") if h]
        png = await run_in_threadpool(lambda: scene_png(session.scene(request.path_params["sid"]), hl))
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def labels(request: Request):
        from gal_ppl.serve.pictures import label_png

        png = await run_in_threadpool(lambda: label_png(session.scene(request.path_params["sid"])))
        return Response(png, media_type="image/png")

    async def look(request: Request):
        d = await _json_body(request)
        return await call(session.look, d.get("sentence"), d.get("scene"))

    async def teach(request: Request):
        d = await _json_body(request)
        return await call(session.teach, d.get("sentence"), d.get("scene"), d.get("objects", []))

    async def ask(request: Request):
        d = await _json_body(request)
        return await call(session.ask, d.get("sentence"), d.get("scene"))

    async def answer(request: Request):
        d = await _json_body(request)
        return await call(session.answer, d.get("sentence"), d.get("scene"), d.get("object"), d.get("answer"))

    async def undo(request: Request):
        return await call(session.undo)

    async def reset(request: Request):
        return await call(session.reset)

    async def save(request: Request):
        d = await _json_body(request)
        return await call(session.save, d.get("name"))

    async def compare(request: Request):
        d = await _json_body(request)
        kw = {}
        if "specs" in d:
            kw["specs"] = d["specs"]
        if "samples" in d:
            kw["sample_counts"] = d["samples"]
        return await call(lambda: session.compare(d.get("sentence"), d.get("scene"), d.get("objects") or None, **kw))

    async def upload(request: Request):
        from gal_ppl.serve.uploads import save_upload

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
            form = await request.form(max_files=2, max_fields=8)
        except Exception as exc:  # malformed multipart
            raise RequestError(f"could not read the upload form: {exc}") from None
        try:
            parts = {}
            for key in ("cloud", "color", "depth"):
                f = form.get(key)
                if f is not None and hasattr(f, "read"):
                    parts[key] = (getattr(f, "filename", key) or key, await f.read())
            fields = {k: v for k, v in form.items() if isinstance(v, str)}
        finally:
            await form.close()
        if sum(len(b) for _, b in parts.values()) > max_upload_bytes:
            return _error(413, f"upload is over the limit of {max_upload_bytes} bytes")
        scene = await run_in_threadpool(save_upload, session, uploads, parts, fields)
        session.add_scene(scene)
        return await call(_scene_info, scene.id)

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
        Route("/api/upload", upload, methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
    ]
    handlers = {404: not_found, HTTPException: http_error, GalError: bad_request, Exception: internal}
    return Starlette(routes=routes, exception_handlers=handlers)
