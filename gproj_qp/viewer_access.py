"""Who may reach the viewer: loopback by default, other machines only with a token.

The viewer's page can pause the simulation and change the stack's priorities, and viser
(its web framework) has no authentication of its own. So :class:`~gproj_qp.viewer.LiveViewer`
and :class:`~gproj_qp.viewer.ReplayViewer` serve on a loopback address (``127.0.0.1``, the
default) unless told otherwise, and a non-loopback host (``0.0.0.0``, a LAN address...) is
refused unless ``allow_remote=True`` (``gproj-qp view --allow-remote``). Then viser itself
still listens on loopback only, and a :class:`TokenGate` on the requested host and port
forwards to it the requests whose URL path starts with a random token printed at start
(``http://host:port/<token>/``; the page's websocket URL is derived from the page's path,
so it carries the token too) and answers every other request ``403 Forbidden``.

The token guards the network port. A user of the same machine can still reach viser's own
loopback port, as with the default viewer.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import secrets
import socket
import threading

from .errors import GprojError

__all__ = ["TokenGate", "check_host", "is_loopback"]

logger = logging.getLogger(__name__)

_MAX_HEAD = 64 * 1024  # [bytes] of an HTTP request's line and headers
_FORBIDDEN = (
    b"HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain; charset=utf-8\r\nConnection: close\r\n"
    b"Content-Length: %d\r\n\r\n%s"
)
_DENIED = b"gproj-qp viewer: this address needs the viewer's token; open the URL printed when it started.\n"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) reaches this machine's loopback only."""
    if host in ("", "*"):
        return False  # every interface
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise GprojError(f"cannot resolve the viewer's host {host!r}: {exc}") from exc
    return bool(infos) and all(ipaddress.ip_address(str(i[4][0]).split("%")[0]).is_loopback for i in infos)


def check_host(host: str, allow_remote: bool) -> bool:
    """True when serving on ``host`` needs a :class:`TokenGate` (a non-loopback host with
    ``allow_remote``); a :class:`~gproj_qp.errors.GprojError` for a non-loopback host
    without it."""
    if not isinstance(host, str):
        raise GprojError(f"host must be a string (an address or a name), got {host!r}")
    if is_loopback(host):
        return False
    if not allow_remote:
        raise GprojError(
            f"host {host!r} would serve the viewer to other machines, and anyone who reaches it could pause the "
            "robot and change its priorities: serve on 127.0.0.1 (the default; an SSH tunnel shows it elsewhere), "
            "or pass --allow-remote (allow_remote=True) to serve it guarded by a token printed at start"
        )
    return True


def _url_host(host: str) -> str:
    if host in ("", "*", "0.0.0.0", "::"):
        return socket.gethostname()
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


class TokenGate:
    """A front door on ``host:port`` (0: a free port) for a server on ``127.0.0.1:backend_port``:
    requests whose path starts with ``/<token>`` are forwarded (the token taken off the
    path), byte for byte both ways after that (websockets too); others get ``403``."""

    def __init__(self, host: str, port: int, backend_port: int, *, token: str | None = None) -> None:
        self.token = token or secrets.token_urlsafe(24)
        self._token = self.token.encode()
        self.backend_port = int(backend_port)
        try:
            family, _, _, _, addr = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM)[0]
            self._sock = socket.create_server(addr[:2], family=family)
        except OSError as exc:
            raise GprojError(f"cannot serve the viewer on {host}:{port} ({exc}); pick another --port") from exc
        self._sock.settimeout(0.25)
        self.host = host
        self.port = int(self._sock.getsockname()[1])
        #: the address to open (the token in its path)
        self.url = f"http://{_url_host(host)}:{self.port}/{self.token}/"
        self.refused = 0  #: requests answered 403
        self._stop = threading.Event()
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept, name="gproj-qp-view-gate", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._sock.close()
        with self._lock:
            for s in list(self._open):
                _close(s)
            self._open.clear()

    # ------------------------------------------------------------------ internals
    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), name="gproj-qp-view-gate-conn", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with self._lock:
            self._open.add(conn)
        backend: socket.socket | None = None
        try:
            conn.settimeout(10.0)
            data = b""
            while b"\r\n\r\n" not in data:
                chunk = conn.recv(4096)
                if not chunk or len(data) > _MAX_HEAD:
                    return
                data += chunk
            line, _, rest = data.partition(b"\r\n")
            parts = line.split(b" ")
            target = parts[1] if len(parts) == 3 else b""
            path, q, query = target.partition(b"?")
            first, _, tail = path[1:].partition(b"/") if path.startswith(b"/") else (b"", b"", b"")
            if not hmac.compare_digest(first, self._token):
                self.refused += 1
                logger.info("viewer: refused a request without the token (%s)", line[:80].decode("latin-1"))
                conn.sendall(_FORBIDDEN % (len(_DENIED), _DENIED))
                return
            target = b"/" + tail + (q + query if q else b"")
            backend = socket.create_connection(("127.0.0.1", self.backend_port), timeout=10.0)
            with self._lock:
                self._open.add(backend)
            backend.sendall(b" ".join([parts[0], target, parts[2]]) + b"\r\n" + rest)
            conn.settimeout(None)
            backend.settimeout(None)
            back = threading.Thread(target=_pipe, args=(backend, conn), daemon=True)
            back.start()
            _pipe(conn, backend)
            back.join()
        except OSError:
            pass
        finally:
            with self._lock:
                self._open.discard(conn)
                if backend is not None:
                    self._open.discard(backend)
            _close(conn)
            if backend is not None:
                _close(backend)


def _pipe(src: socket.socket, dst: socket.socket) -> None:
    """Copy ``src`` to ``dst`` until either ends; then end both (which ends the copy the
    other way: an HTTP response, a websocket closed by either side)."""
    try:
        while True:
            chunk = src.recv(65536)
            if not chunk:
                break
            dst.sendall(chunk)
    except OSError:
        pass
    for s in (src, dst):
        with contextlib.suppress(OSError):
            s.shutdown(socket.SHUT_RDWR)


def _close(s: socket.socket) -> None:
    with contextlib.suppress(OSError):
        s.close()
