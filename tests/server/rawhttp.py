"""Requests written byte by byte on a real socket (to 127.0.0.1 only): what httpx would not
send (a body that never comes, headers that trickle) and what it would hide (when the server
answered, whether it closed the connection)."""
from __future__ import annotations

import socket
import time


def connect(port: int, timeout: float = 5.0) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    s.settimeout(timeout)
    return s


def head(method: str, path: str, port: int, headers: dict[str, str]) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", *(f"{k}: {v}" for k, v in headers.items())]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def chunk(data: bytes) -> bytes:
    return f"{len(data):x}\r\n".encode() + data + b"\r\n"


def send_quietly(s: socket.socket, data: bytes) -> bool:
    """Send; False if the server has closed its side already (it answered early)."""
    try:
        s.sendall(data)
        return True
    except (BrokenPipeError, ConnectionResetError):
        return False


def read_answer(s: socket.socket) -> tuple[int, bytes]:
    """The status code and the answer (its headers and, as long as its Content-Length says, its body)."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        try:
            part = s.recv(65536)
        except ConnectionResetError:
            break
        if not part:
            break
        buf += part
    if not buf.startswith(b"HTTP/1.1 "):
        raise AssertionError(f"no HTTP answer: {buf[:200]!r}")
    header, _, body = buf.partition(b"\r\n\r\n")
    length = next((int(line.split(b":", 1)[1]) for line in header.lower().split(b"\r\n")
                   if line.startswith(b"content-length:")), 0)
    while len(body) < length:
        try:
            part = s.recv(65536)
        except ConnectionResetError:
            break
        if not part:
            break
        body += part
    return int(buf.split(b" ", 2)[1]), header + b"\r\n\r\n" + body


def closed_within(s: socket.socket, seconds: float) -> float | None:
    """Seconds until the server closed the connection (reading and dropping what it sends), or None."""
    start = time.monotonic()
    s.settimeout(0.25)
    while time.monotonic() - start < seconds:
        try:
            if s.recv(65536) == b"":
                return time.monotonic() - start
        except socket.timeout:
            continue
        except (ConnectionResetError, OSError):
            return time.monotonic() - start
    return None
