"""``pineye serve``: a local page that plans from a form (Starlette + Jinja2, server-rendered).

Why Starlette: it is the small, well-kept ASGI toolkit under FastAPI (same maintainers'
ecosystem, typed, with a test client), it renders Jinja2 templates and reads multipart forms
with size limits, and it brings few dependencies (anyio). The page needs no schema layer:
every value is checked by pineye's own CLI parsers and library (pineye.web.service), so the
messages are the CLI's. FastAPI would add pydantic for models this app does not use.

Routes
  GET  /           the form
  POST /plan       the plan page (or, with ``Accept: application/json``, the CLI's --json)
  POST /api/plan   the CLI's ``pineye plan --json`` (form, multipart or a JSON object)
  GET  /healthz    {"warm": true/false}

Nothing is written to disk: uploads stay in memory (the request body is limited to
``MAX_BODY_BYTES``, below Starlette's in-memory spool size), figures are rendered into bytes
and embedded in the page as data: URIs, which are also the download links.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from importlib import resources

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, PlainTextResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.templating import Jinja2Templates

from . import service

log = logging.getLogger("pineye.web")

MAX_BODY_BYTES = service.MAX_UPLOAD_BYTES  # the whole request, so an upload never spools to disk
MAX_FIELDS = 40
SECURITY_HEADERS = [
    (b"content-security-policy",
     b"default-src 'none'; img-src 'self' data:; style-src 'self'; form-action 'self'; "
     b"base-uri 'none'; frame-ancestors 'none'"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cache-control", b"no-store"),
]
FORM_FIELDS = ("eye", "direction", "deviation", "procedure", "cap", "share", "resect_cap",
               "criterion", "refraction", "axial_length") + service.MODEL_FIELDS + tuple(
                   f"m_{p}" for p in service.POSITIONS)


def _package_dir(name: str) -> str:
    return str(resources.files("pineye.web").joinpath(name))


templates = Jinja2Templates(directory=_package_dir("templates"))


# ----------------------------------------------------------------------------- middleware


class LimitAndHeaders:
    """Pure ASGI middleware: refuse request bodies over ``limit`` bytes with 413 (read before
    the app sees them, so nothing large is parsed or spooled), and add the security headers
    to every response."""

    def __init__(self, app, limit: int = MAX_BODY_BYTES):
        self.app = app
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = dict(message)
                message["headers"] = list(message.get("headers", [])) + SECURITY_HEADERS
            await send(message)

        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        too_large = False
        if declared is not None:
            try:
                too_large = int(declared) > self.limit
            except ValueError:
                too_large = False
        body = b""
        if not too_large and scope.get("method") in ("POST", "PUT", "PATCH"):
            while True:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                body += message.get("body", b"")
                if len(body) > self.limit:
                    too_large = True
                    break
                if not message.get("more_body"):
                    break
        if too_large:
            response = _too_large(scope)
            return await response(scope, receive, send_with_headers)

        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send_with_headers)


def _too_large(scope):
    msg = (f"the request is larger than {MAX_BODY_BYTES // 1024} kB (a patient file is about "
           "10 kB)")
    accept = dict(scope.get("headers") or []).get(b"accept", b"").decode("latin-1")
    if scope.get("path", "").startswith("/api/") or "application/json" in accept:
        return JSONResponse({"error": msg}, status_code=413)
    return HTMLResponse(f"<!doctype html><title>pineye: refused</title><p>{msg}.</p>"
                        "<p><a href=\"/\">Back to the form</a></p>", status_code=413)


# ----------------------------------------------------------------------------- helpers


def _wants_json(request: Request) -> bool:
    accept = request.headers.get("accept", "")
    return "application/json" in accept and "text/html" not in accept


async def _read_request(request: Request):
    """(fields: dict of str, upload: (filename, bytes) or None) from a form, a multipart
    upload or (API) a JSON object; InputProblem for what cannot be read."""
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("application/json"):
        try:
            data = json.loads(await request.body() or b"{}")
        except ValueError as exc:
            raise service.InputProblem(f"the request body is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise service.InputProblem("the request body must be a JSON object of form fields")
        return {k: ("" if v is None else str(v)) for k, v in data.items()}, None
    try:
        form = await request.form(max_files=1, max_fields=MAX_FIELDS)
    except HTTPException as exc:
        raise service.InputProblem(f"the form could not be read: {exc.detail}") from None
    try:
        fields, upload = {}, None
        for key, value in form.multi_items():
            if hasattr(value, "read"):  # an UploadFile
                if key == "patient_file":
                    data = await value.read(MAX_BODY_BYTES + 1)
                    if data:
                        upload = (value.filename or "upload.urdf", data)
            else:
                fields[key] = value
        return fields, upload
    finally:
        await form.close()


def _context(request, values, *, result=None, errors=None, general=None):
    return {"request": request, "values": values, "result": result, "errors": errors or {},
            "general": general or [], "positions": service.CHART_ROWS,
            "procedures": service.PROCEDURES, "warm": request.app.state.warm,
            "model_choices": service.model_choices(),
            "max_upload_kb": service.MAX_UPLOAD_BYTES // 1024,
            "nine_fit_notice": service.NINE_FIT_NOTICE,
            "nine_open": any(k.startswith("m_") and v for k, v in values.items())
            or any(k.startswith("m_") for k in (errors or {}))}


def _page_result(result: service.PlanResult) -> dict:
    """What the template shows of a result, figures as data: URIs."""
    req = result.request
    t0 = time.perf_counter()
    hess_png = service.hess_figure(result.hess, "png")
    dose_png = (None if result.dose_response is None else
                service.dose_response_figure(result.dose_response, req.deviation_pd, req.kind,
                                             "png"))
    figures_ms = (time.perf_counter() - t0) * 1e3

    def grid(rows):
        by = {r.position: r for r in rows}
        return [[(p, by[p].horizontal_pd) for p in row] for row in service.CHART_ROWS]

    ng = result.ninegaze
    measured = None
    if req.measured is not None:
        by_pre = {r.position: r.horizontal_pd for r in ng.preop}
        measured = [[(p, req.measured.get(p), None if p not in req.measured
                      else req.measured[p] - by_pre[p]) for p in row]
                    for row in service.CHART_ROWS]
    return {
        "r": result,
        "plan_json": service.plan_json_text(result),
        "json_uri": service.data_uri(service.plan_json_text(result).encode(), "application/json"),
        "text_uri": service.data_uri(result.plan_text.encode(), "text/plain"),
        "hess_uri": service.data_uri(hess_png, "image/png"),
        "dose_uri": None if dose_png is None else service.data_uri(dose_png, "image/png"),
        "uncertainty_uri": (None if result.uncertainty is None else
                            service.data_uri(service.uncertainty_png(result.uncertainty),
                                             "image/png")),
        "pre": grid(ng.preop),
        "post": None if ng.postop is None else grid(ng.postop),
        "measured": measured,
        "timings_ms": {**result.timings_ms, "figures": figures_ms},
    }


# ----------------------------------------------------------------------------- routes


async def index(request: Request):
    values = {"eye": "right", "procedure": "unilateral"}
    return templates.TemplateResponse(request, "index.html", _context(request, values))


async def _plan(request: Request, clinical: bool = True):
    """(result, values) or raises InputProblem; values are the submitted fields (sticky)."""
    fields, upload = await _read_request(request)
    values = {k: fields.get(k, "") for k in FORM_FIELDS}
    try:
        result = await run_in_threadpool(service.plan_from_form, fields, upload, clinical)
    except service.InputProblem as exc:
        exc.values = values
        raise
    return result, values


async def plan_page(request: Request):
    t0 = time.perf_counter()
    json_wanted = _wants_json(request)
    try:
        result, values = await _plan(request, clinical=not json_wanted)
    except service.InputProblem as exc:
        if json_wanted:
            return JSONResponse({"error": exc.message, "field": exc.field}, status_code=400)
        values = getattr(exc, "values", {})
        errors = {exc.field: exc.message} if exc.field else {}
        general = [] if exc.field else [exc.message]
        return templates.TemplateResponse(
            request, "index.html", _context(request, values, errors=errors, general=general),
            status_code=400)
    if json_wanted:
        return JSONResponse(result.plan_json)
    shown = await run_in_threadpool(_page_result, result)
    response = templates.TemplateResponse(request, "index.html",
                                          _context(request, values, result=shown))
    log.info("plan page: %s in %.0f ms (%s)", result.plan_text.splitlines()[0],
             (time.perf_counter() - t0) * 1e3,
             ", ".join(f"{k} {v:.0f}" for k, v in shown["timings_ms"].items()))
    return response


async def api_plan(request: Request):
    try:
        result, _ = await _plan(request, clinical=False)
    except service.InputProblem as exc:
        return JSONResponse({"error": exc.message, "field": exc.field}, status_code=400)
    return JSONResponse(result.plan_json)


async def healthz(request: Request):
    return JSONResponse({"warm": request.app.state.warm,
                         "warm_up_s": request.app.state.warm_up_s})


async def server_error(request: Request, exc: Exception):
    log.exception("unexpected error on %s", request.url.path)
    return PlainTextResponse("pineye serve: internal error (see the server log)", 500)


async def not_found(request: Request, exc: HTTPException):
    return PlainTextResponse(exc.detail or "not found", exc.status_code)


# ----------------------------------------------------------------------------- the app


def create_app(*, warm: bool = True, allowed_hosts=None) -> Starlette:
    """The web app. ``warm``: compile a plan page at start-up (logged) so that the first
    request is fast; ``allowed_hosts``: Host names accepted (DNS-rebinding guard when bound
    to localhost; None accepts any)."""

    @contextlib.asynccontextmanager
    async def lifespan(app):
        if warm:
            log.info("pineye serve: warming up (compiling the model; the first plan in a "
                     "process takes seconds)...")
            t0 = time.perf_counter()
            steps = await run_in_threadpool(service.warm_up, log.info)
            app.state.warm_up_s = time.perf_counter() - t0
            app.state.warm = True
            log.info("pineye serve: warm after %.1f s (%s); plans now take milliseconds",
                     app.state.warm_up_s, ", ".join(f"{k} {v:.1f} s" for k, v in steps.items()))
        yield

    middleware = [Middleware(LimitAndHeaders)]
    if allowed_hosts:
        middleware.append(Middleware(TrustedHostMiddleware, allowed_hosts=list(allowed_hosts)))
    app = Starlette(
        routes=[
            Route("/", index, methods=["GET"]),
            Route("/plan", plan_page, methods=["POST"]),
            Route("/api/plan", api_plan, methods=["POST"]),
            Route("/healthz", healthz, methods=["GET"]),
            Mount("/static", StaticFiles(directory=_package_dir("static")), name="static"),
        ],
        middleware=middleware,
        exception_handlers={500: server_error, HTTPException: not_found},
        lifespan=lifespan,
    )
    app.state.warm = False
    app.state.warm_up_s = None
    return app
