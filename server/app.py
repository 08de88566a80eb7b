"""The FastAPI application: settings, migrations at start, the worker, routes and pages."""
from __future__ import annotations

import gc
import logging
from contextlib import asynccontextmanager
from pathlib import Path

import fastapi_offline
from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.middleware.gzip import GZipMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.engine import make_url

from server.api import participant_router, router
from server.config import Settings, StudyDefaults, get_settings, load
from server.db import Database
from server.error_handlers import install_error_handlers
from server.limits import BodyLimit
from server.migrate import upgrade, wait_for_database
from server.pages import install_log_masking, mount_static
from server.pages import router as pages_router
from server.render import Renderer
from server.services import ensure_admin_token
from server.timing import ServerTiming
from server.vote_batch import VoteWriter
from server.worker import Worker

log = logging.getLogger("prefnav.server")
FRONTEND = Path(__file__).resolve().parent.parent / "frontend"


#: Swagger UI's files as the ``fastapi-offline`` package ships them (Swagger UI 5, which renders
#: OpenAPI 3.1); FastAPI's own /docs loads them from a CDN, a blank page on a lab server without
#: internet. ReDoc is off: its bundle fetches its logo from cdn.redoc.ly whatever its options.
DOCS_ASSETS = Path(fastapi_offline.__file__).resolve().parent / "static"
DOCS_ASSETS_URL = "/api-docs-assets"


def install_api_docs(app: FastAPI) -> None:
    app.mount(DOCS_ASSETS_URL, StaticFiles(directory=DOCS_ASSETS), name="api-docs-assets")

    @app.get("/docs", include_in_schema=False)
    def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - API",
                                   swagger_js_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{root}{DOCS_ASSETS_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{root}{DOCS_ASSETS_URL}/favicon.png",
                                   oauth2_redirect_url=None)


def create_app(settings: Settings | None = None, start_worker: bool | None = None) -> FastAPI:
    settings = settings or get_settings()
    load(StudyDefaults)  # a bad PREFNAV_STUDY_* stops the start, not every later POST /api/studies
    if start_worker is None:
        start_worker = settings.run_worker
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    # A SQLite file in the folder just created opens at once or never (permissions, a full
    # disk): only a server database is worth waiting for.
    wait_s = 0.0 if make_url(settings.url).get_backend_name() == "sqlite" else settings.db_wait_s
    failures = wait_for_database(settings.url, wait_s)
    if failures:
        log.info("database accepted a connection after %d refused attempts", failures)
    upgrade(settings.url)
    db = Database(settings.url)
    with db.session() as s:
        fresh = ensure_admin_token(s, settings.admin_token)
    if fresh:
        # Printed once: only its hash is stored.
        print(f"prefnav: generated admin token (shown once, keep it): {fresh}", flush=True)
    if start_worker:  # the worker is a thread of this process: its torch is this process's
        from server.worker_process import limit_torch_threads

        limit_torch_threads(settings.worker_threads)
    renderer = Renderer(settings.controller, settings.policy)
    worker = Worker(db, renderer, attempts=settings.job_attempts, poll_s=settings.worker_poll_s,
                    retry_delay_s=settings.job_retry_delay_s)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        install_log_masking()  # uvicorn may have configured its loggers after create_app
        if settings.viser_enabled:
            from server.viewer import StudyViewer

            app.state.viewer = StudyViewer(db, lambda: app.state.notify(), host=settings.viser_host or settings.host,
                                           port=settings.viser_port, admin_token=settings.admin_token,
                                           votes=app.state.votes).start()
            print(f"prefnav: participant viewer (viser) on port {app.state.viewer.port}", flush=True)
        if settings.gc_freeze:
            # A full collection walks every tracked object, ~145 ms for what start-up leaves,
            # holding the GIL; they live as long as the server, so they are frozen out of it:
            # the controller too (loaded now, not at the first render), and before the worker
            # starts, so that no job's short-lived objects are frozen with them.
            if start_worker:  # a server whose worker is its own process never renders
                try:
                    renderer.controller  # noqa: B018 - loads it
                except Exception:  # noqa: BLE001 - as before: the first job fails with it, on the dashboard
                    log.exception("could not load the controller at start")
            gc.collect()
            gc.freeze()
        if start_worker:
            worker.start()
        yield
        if app.state.viewer is not None:
            app.state.viewer.stop()
        app.state.votes.close()  # what was queued is written before the database goes
        worker.shutdown()
        db.dispose()

    app = FastAPI(title="prefnav study server", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Preference studies for adaptable robot navigation (Choi et al., ICRA 2020).")
    app.state.settings, app.state.db, app.state.worker = settings, db, worker
    app.state.admin_token_generated = fresh
    app.state.notify = worker.notify
    app.state.votes = VoteWriter(db, on_commit=lambda: app.state.notify(), max_batch=settings.vote_batch_max)
    app.state.viewer = None  # the viser participant viewer, started in the lifespan
    # A pair is ~0.5 MB of JSON and about a fifth of that gzipped.
    app.add_middleware(GZipMiddleware, minimum_size=1024)
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(ServerTiming)  # outermost: the app's whole share of each answer

    install_error_handlers(app)

    # Requests are matched against the routes in order: the participants' first.
    app.include_router(participant_router)
    app.include_router(router)
    app.include_router(pages_router)
    install_api_docs(app)
    mount_static(app)
    install_log_masking()
    return app
