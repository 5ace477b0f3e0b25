"""A REST flood at a fixed request rate, run as its own process (``teleop-bench live --flood``,
reliability test 9).

``python -m teleop_bench.flood URL RATE SECONDS CONNECTIONS``: ``CONNECTIONS`` threads, each
with one keep-alive HTTP/1.1 connection, send paced ``GET`` requests over the station's read
routes, in turn, for ``SECONDS``; the process prints one JSON line ``{"sent": n, "status":
{code: count}, "rate": achieved}``. Raw sockets rather than an HTTP client library: the flood
must cost the machine much less than the server's answers, or it measures itself. A separate
process, so its interpreter does not share a GIL with whoever measures.
"""

from __future__ import annotations

import json
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from urllib.parse import urlsplit

PATHS = ("/api/health", "/api/state", "/api/config", "/api/faults")


def _read_response(sock: socket.socket, buf: bytearray) -> int:
    """Read one response off the connection (status line, headers, Content-Length body)."""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        buf += chunk
    head, _, rest = bytes(buf).partition(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split()[1])
    length = 0
    for line in lines[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    while len(rest) < length:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        rest += chunk
    buf[:] = rest[length:]
    return status


def command(url: str, rate: float, seconds: float, connections: int = 4) -> list[str]:
    """The command line that runs :func:`flood` in its own process."""
    return [sys.executable, "-m", "teleop_bench.flood", url, str(rate), str(seconds),
            str(connections)]  # fmt: skip


def flood(url: str, rate: float, seconds: float, connections: int) -> dict[str, object]:
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    status: Counter[int] = Counter()
    lock = threading.Lock()
    t_end = time.monotonic() + seconds
    period = connections / rate

    def worker(k: int) -> None:
        sock = socket.create_connection((host, port), timeout=5)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        buf = bytearray()
        t_next = time.monotonic() + k * period / connections
        n = k
        try:
            while True:
                now = time.monotonic()
                if now >= t_end:
                    return
                if t_next > now:
                    time.sleep(t_next - now)
                t_next += period
                path = PATHS[n % len(PATHS)]
                n += 1
                sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
                code = _read_response(sock, buf)
                with lock:
                    status[code] += 1
        finally:
            sock.close()

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(connections)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    sent = sum(status.values())
    return {"sent": sent, "status": dict(status), "rate": sent / (time.monotonic() - t0)}


def main(argv: Sequence[str]) -> int:
    """``teleop-bench flood URL RATE SECONDS [CONNECTIONS]``: prints the result as JSON."""
    if len(argv) not in (3, 4):
        print("usage: teleop-bench flood URL RATE SECONDS [CONNECTIONS]", file=sys.stderr)
        return 2
    try:
        rate, seconds = float(argv[1]), float(argv[2])
        connections = int(argv[3]) if len(argv) == 4 else 4
    except ValueError as exc:
        print(f"teleop-bench flood: {exc}", file=sys.stderr)
        return 2
    if not (rate > 0 and seconds > 0 and connections > 0):
        print("teleop-bench flood: require RATE, SECONDS and CONNECTIONS > 0", file=sys.stderr)
        return 2
    print(json.dumps(flood(argv[0], rate, seconds, connections)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
