"""gal serve: teach the model in the browser (look, teach, ask me, compare inference)."""

from __future__ import annotations

import socket
from pathlib import Path

from gal_ppl.commands._common import add_presuppose, port, positive_float, positive_int, set_threads
from gal_ppl.errors import GalError

HELP = "a local web page to teach the model new words by pointing, and to compare inference"
DESCRIPTION = ("Start a local web server (127.0.0.1 unless --host says otherwise) with a page where you "
               "pick or upload a scene, type a sentence, see the beam, the selection and the classifiers, "
               "click the objects the sentence describes and teach it (online EM steps), let the model ask "
               "the most informative question, and compare inference strategies. With no MODEL, the default "
               "toys data and a bootstrapped model are built on first use (as gal demo does) and cached. "
               "See docs/serve.md.")


def add_arguments(p) -> None:
    p.add_argument("model", metavar="MODEL", nargs="?", default=None,
                   help="a model folder (default: bootstrap one on the data, cached)")
    p.add_argument("--data", metavar="DIR", default=None,
                   help="dataset folder whose scenes the page shows (default: the toys benchmark of "
                        "gal demo, rendered if missing)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--allow-host", metavar="NAME", action="append", default=[],
                   help="a host name (or NAME:PORT) the server answers to besides its loopback names and, "
                        "when not bound to loopback, this machine's addresses; repeat for more (see "
                        "docs/security.md)")
    p.add_argument("--port", type=port, default=8000, help="port (default 8000; 0 picks a free one)")
    p.add_argument("--models", metavar="DIR", default=None,
                   help="where 'Save model' writes model folders (default: CACHE/serve/models)")
    p.add_argument("--cache", metavar="DIR", default=None,
                   help="cache folder (default $GAL_CACHE_HOME or ~/.cache/gal-ppl)")
    p.add_argument("--inference", default="exact", metavar="NAME",
                   help="strategy for looks and lessons (default exact; 'ask me' always uses exact)")
    add_presuppose(p)
    p.add_argument("--lesson-passes", type=positive_int, default=20, metavar="K",
                   help="online EM updates per lesson (default 20)")
    p.add_argument("--learning-rate", type=positive_float, default=0.1,
                   help="step size of a lesson's updates (default 0.1, the paper's)")
    p.add_argument("--max-upload-mb", type=positive_float, default=32.0, help="largest upload in MiB (default 32)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or request log")


def link(host: str, port: int) -> str:
    """The address to print: a wildcard bind (``0.0.0.0``, ``::``) is opened on this machine
    through loopback (``http://0.0.0.0:PORT/`` does not work in every browser, and the host
    check would not answer it)."""
    if host in ("0.0.0.0", ""):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def run(args) -> int:
    set_threads()
    if args.lesson_passes < 1 or not (args.learning_rate > 0) or not (args.max_upload_mb > 0):
        raise GalError("--lesson-passes, --learning-rate and --max-upload-mb must be positive")
    import uvicorn  # noqa: PLC0415  off gal --help's path

    from gal_ppl.inference import get_strategy  # noqa: PLC0415  off gal --help's path
    from gal_ppl.joint import JointModel  # noqa: PLC0415  off gal --help's path
    from gal_ppl.serve.app import create_app  # noqa: PLC0415  off gal --help's path
    from gal_ppl.serve.defaults import cache_home, default_model, load_data  # noqa: PLC0415  off gal --help's path
    from gal_ppl.serve.guard import allowed_hosts, is_loopback  # noqa: PLC0415  off gal --help's path
    from gal_ppl.serve.session import TeachingSession, freeze_loaded  # noqa: PLC0415  off gal --help's path

    get_strategy(args.inference)  # a bad name fails now, not on the first click
    allowed_hosts("127.0.0.1", None, args.allow_host)  # and so does a bad --allow-host
    cache = Path(args.cache).expanduser() if args.cache else cache_home()
    say = (lambda m: None) if args.quiet else (lambda m: print(m, flush=True))
    model = JointModel.load(args.model) if args.model else None
    data = load_data(args.data, extractor=model.extractor if model else None, announce=say,
                     progress=not args.quiet)
    if model is None:
        model, folder = default_model(data, cache, announce=say)
        source = f"bootstrapped model ({folder.name}) on {data.name}"
    else:
        source = f"model folder {Path(args.model).name} on {data.name}"
    models_dir = Path(args.models).expanduser() if args.models else cache / "serve" / "models"
    models_dir.mkdir(parents=True, exist_ok=True)
    session = TeachingSession(model, data.scenes, models_dir, inference=args.inference,
                              presuppose=args.presuppose, lesson_passes=args.lesson_passes,
                              learning_rate=args.learning_rate,
                              source=source)
    freeze_loaded()   # the loaded model out of the collector's generations: no lesson walks it
    # bind first, so the printed address is the real one (also with --port 0)
    family = socket.AF_INET6 if ":" in args.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((args.host, args.port))
        sock.listen(128)  # connections wait in the backlog from now on, not refused before uvicorn starts
    except OSError as exc:
        raise GalError(f"cannot listen on {args.host}:{args.port}: {exc}") from None
    host, port = sock.getsockname()[:2]
    hosts = allowed_hosts(host, port, args.allow_host)
    app = create_app(session, max_upload_bytes=int(args.max_upload_mb * 1024 * 1024),
                     upload_dir=cache / "serve" / "uploads", hosts=hosts)
    print(f"gal serve: {source}; {len(data.scenes)} scenes; saved models go to {models_dir}", flush=True)
    print(f"gal serve: open {link(host, port)}  (Ctrl-C stops)", flush=True)
    if not is_loopback(host):
        names = sorted({n for n, _ in hosts} - {"localhost", "127.0.0.1", "::1"})
        print("gal serve: warning: listening beyond this machine; anyone who can reach it can teach the model. "
              f"Host names answered besides loopback: {', '.join(names) or 'none'} (add with --allow-host)",
              flush=True)
    config = uvicorn.Config(app, log_level="warning" if args.quiet else "info", access_log=not args.quiet)
    uvicorn.Server(config).run(sockets=[sock])
    return 0
