"""A WebSocket client on a bare socket that never reads what the server sends.

Libraries' clients read on a thread or task of their own and buffer what comes in, so with them a
"client that does not read" still drains the server's answers. This one does the opening handshake
(RFC 6455 section 4.1), then only writes masked text frames (section 5.2), on a socket with a small
receive buffer: the server's sends stop once the kernel's buffers are full, as with a stuck client.
"""

from __future__ import annotations

import base64
import os
import socket
import struct

RECEIVE_BUFFER_BYTES = 64 * 1024


class NeverReadingClient:
    """connect(host, port, path); send_text(...) as often as wanted; close()."""

    def __init__(self, host: str, port: int, path: str = "/v1/stream", timeout_s: float = 10.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.sock.settimeout(timeout_s)
        self.sock.connect((host, port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:  # the handshake's answer, and nothing after it is ever read
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        if not head.startswith(b"HTTP/1.1 101"):
            raise ConnectionError(f"handshake refused: {head[:200]!r}")

    def send_text(self, text: str) -> None:
        """One masked text frame (FIN, opcode 1); blocks while the server does not read."""
        payload = text.encode()
        n = len(payload)
        if n < 126:
            header = struct.pack("!BB", 0x81, 0x80 | n)
        elif n < 1 << 16:
            header = struct.pack("!BBH", 0x81, 0x80 | 126, n)
        else:
            header = struct.pack("!BBQ", 0x81, 0x80 | 127, n)
        mask = os.urandom(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(header + mask + masked)

    def close(self) -> None:
        self.sock.close()
