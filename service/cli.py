"""The ``fracture`` command: ``serve`` runs the HTTP service; every other verb is the engine's.

``fracture serve [--host H] [--port P] [--workers N] [--data-dir DIR]``; ``fracture run …`` and
``fracture info …`` go to ``fracture.cli.main``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from typing import NoReturn

SERVE_HELP = "serve the HTTP API, the browser page and the worker pool"


def serve_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fracture serve", description=SERVE_HELP + " (settings: FRACTURE_* variables)")
    p.add_argument("--host", help="bind address (FRACTURE_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (FRACTURE_PORT, default 8000; 0 picks a free one)")
    p.add_argument("--workers", type=int, help="worker processes (FRACTURE_WORKERS, default: CPU count)")
    p.add_argument("--data-dir", help="job store and cache (FRACTURE_DATA_DIR, default ./data)")
    return p


def serve(argv: list[str]) -> int:
    args = serve_parser().parse_args(argv)
    from .config import SettingsError, load_settings

    try:
        settings = load_settings(host=args.host, port=args.port, workers=args.workers, data_dir=args.data_dir)
    except SettingsError as exc:
        print(f"fracture serve: {exc}", file=sys.stderr)
        return 2

    import uvicorn

    from . import logs
    from .http_server import server_options
    from .main import create_app

    logs.configure(settings.log_level)
    app = create_app(settings)
    # uvicorn takes SIGTERM/SIGINT over while it serves, drains, then restores the handlers it
    # found and re-raises the signal. With this handler in place (instead of the default, which
    # dies of the signal: status 143) the re-raise ends the process with status 0 after a
    # drained stop; a signal before uvicorn starts serving stops the process the same way.
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _exit_cleanly)
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_config=None,
        log_level=settings.log_level,
        access_log=False,
        # open SSE streams must not hold up shutdown; running jobs get shutdown_grace_s after this
        timeout_graceful_shutdown=5,
        server_header=False,
        # requests uvicorn itself refuses (a 10 MB query string) are answered as problems too
        **server_options(settings),
    )
    return 0


def _exit_cleanly(signum: int, frame: object) -> None:
    raise SystemExit(0)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "serve":
        return serve(args[1:])
    if not args or args[0] in ("-h", "--help"):
        try:
            print(
                "usage: fracture {serve,run,info} ...\n\n"
                f"  serve   {SERVE_HELP}\n"
                "  run     fracture a mesh into a zip of pieces\n"
                "  info    what a mesh file holds and what is wrong with it\n\n"
                "`fracture VERB --help` for a verb's options.",
                flush=True,
            )
        except BrokenPipeError:  # `fracture --help | head -0`: end quietly, as fracture.cli does
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
        return 0 if args else 2
    from fracture.cli import main as engine_main

    return engine_main(args)


#: the engine's verbs: one job (or one report) and the process ends
ONE_SHOT = ("run", "info")
#: glibc's mallopt parameters, and what a one-shot run sets them to: arrays up to 32 MiB come from
#: the heap, and freed memory stays there (up to 1 GiB) for the next array, instead of each large
#: temporary being mapped, faulted in page by page and unmapped again (the dynamic threshold only
#: rises once a mapping is freed): a third fewer page faults on a 20k-triangle sphere into 100
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 32 << 20  # glibc's ceiling for it on 64-bit systems
_TRIM_THRESHOLD = 1 << 30


def _keep_freed_memory() -> None:
    """Tune glibc's allocator for one job that then exits (see above); elsewhere, or where the
    user tunes it already (``MALLOC_*``, ``GLIBC_TUNABLES``), nothing."""
    if any(name.startswith("MALLOC_") or name == "GLIBC_TUNABLES" for name in os.environ):
        return
    with contextlib.suppress(ImportError, OSError, AttributeError):
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)
        libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD)


def entry() -> NoReturn:
    """The ``fracture`` command (the console script): ``main`` in a process of its own.

    A one-shot verb tunes the allocator first, and ends the process without the interpreter's
    teardown once its output is flushed: freeing every module and array on the way out took
    40-100 ms of a 0.8 s ``fracture run``, and nothing is left to write (the zip is closed, there
    are no threads). ``serve`` ends the usual way, and so does a test calling ``main``."""
    args = sys.argv[1:]
    one_shot = bool(args) and args[0] in ONE_SHOT
    if one_shot:
        _keep_freed_memory()
    status = main(args)
    if not one_shot:
        sys.exit(status)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status)


if __name__ == "__main__":
    entry()
