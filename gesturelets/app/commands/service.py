"""Service commands: ``gesturelets serve`` (the FastAPI app on uvicorn) and ``gesturelets openapi``
(regenerate ``openapi/openapi.json``). The streaming helper adds ``stream-client`` here."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from gesturelets.app.http_timeouts import header_timeout_protocol
    from gesturelets.app.main import create_app
    from gesturelets.app.settings import Settings
    from gesturelets.app.storage import DataDirLock

    overrides = {}
    if args.host is not None:
        overrides["host"] = args.host
    if args.port is not None:
        overrides["port"] = args.port
    if args.data_dir is not None:
        overrides["data_dir"] = args.data_dir
    if args.gesture_model is not None:
        overrides["gesture_model"] = args.gesture_model
    settings = Settings(**overrides)
    settings.check_binding()  # raises UserError: a non-loopback host needs GESTURE_API_TOKEN
    DataDirLock(settings.data_dir).acquire().release()  # one line now, not a traceback from the lifespan
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                ws_max_size=settings.ws_max_message_bytes, timeout_graceful_shutdown=5,
                http=header_timeout_protocol(settings.header_timeout_s))
    return 0


def _openapi(args: argparse.Namespace) -> int:
    from gesturelets.app.main import openapi_document

    text = json.dumps(openapi_document(), indent=2, sort_keys=False) + "\n"
    if args.out == "-":
        sys.stdout.write(text)
    else:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(out)
        print(json.dumps({"written": str(out), "paths": len(json.loads(text)["paths"])}))
    return 0


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the service (REST + WebSocket + dashboard) on uvicorn",
                       description="Run the gesturelets service. Settings come from GESTURE_* environment "
                                   "variables (GESTURE_DATA_DIR, GESTURE_API_TOKEN, ...); --host/--port "
                                   "override GESTURE_HOST/GESTURE_PORT. A non-loopback host needs a token.")
    p.add_argument("--host", default=None, help="bind address (default GESTURE_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (default GESTURE_PORT or 8000)")
    p.add_argument("--data-dir", default=None, help="data folder (default GESTURE_DATA_DIR)")
    p.add_argument("--gesture-model", default=None, dest="gesture_model", metavar="NAME|FOLDER",
                   help="the gesture model to activate: a shipped model's name (research, synthetic), or a model "
                        "folder installed on first run (default GESTURE_GESTURE_MODEL, else the default shipped "
                        "model)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=_serve)

    p = sub.add_parser("openapi", help="write the OpenAPI document generated from the app",
                       description="Regenerate the REST spec: gesturelets openapi --out openapi/openapi.json")
    p.add_argument("--out", default="openapi/openapi.json", help="output file, or - for stdout")
    p.set_defaults(func=_openapi)

    from gesturelets.app.stream_client import register_parser as _register_stream_client
    _register_stream_client(sub)  # stream-client (owned by the streaming side: app/stream_client.py)
