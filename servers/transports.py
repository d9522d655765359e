"""Running a `NodriftServer` over stdio or streamable HTTP."""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import socket
import sys
from collections.abc import Iterator

import anyio

from servers.app import NodriftServer
from servers.errors import ServersError

log = logging.getLogger("nodrift")
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


class TransportError(ServersError):
    """The server cannot be started on the requested transport."""


def configure_logging(level: str = "INFO") -> None:
    """Plain log lines on stderr: stdout belongs to the protocol."""
    logging.basicConfig(stream=sys.stderr, level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        force=True)


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send whatever writes to fd 1 (imports that print, C libraries) to stderr meanwhile."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run_stdio(server: NodriftServer) -> None:
    anyio.run(server.mcp.run_stdio_async)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on (host, port), or a `TransportError` that says what to do."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise TransportError(f"port {port} on {host} is already in use; pass another with --port N "
                                 "(or stop the process holding it)") from None
        raise TransportError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def run_http(server: NodriftServer, host: str, port: int) -> None:
    """Serve streamable HTTP at ``http://HOST:PORT/mcp``; every request needs a bearer token."""
    import uvicorn

    if host not in LOCAL_HOSTS:
        log.warning("listening on %s: reachable beyond this machine; every request still needs a token", host)
    sock = bind(host, port)
    app = server.mcp.streamable_http_app(host=host)
    config = uvicorn.Config(app, log_level="warning", log_config=None)
    log.info("%s serving streamable HTTP on http://%s:%d/mcp", server.name, host, sock.getsockname()[1])
    anyio.run(uvicorn.Server(config).serve, [sock])
