"""A minimal fake rosbridge server: a WebSocket endpoint (RFC 6455, stdlib only) that records every JSON
operation its clients send (``advertise``, ``publish``, ...) and answers nothing, as rosbridge does for
publishers."""

from __future__ import annotations

import base64
import hashlib
import json
import socket
import struct
import threading

GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


class FakeRosbridge:
    def __init__(self):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.ops: list[dict] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        request = b""
        while b"\r\n\r\n" not in request:
            request += conn.recv(4096)
        head, _, rest = request.partition(b"\r\n\r\n")
        key = next(
            line.split(b":", 1)[1].strip()
            for line in head.split(b"\r\n")
            if line.lower().startswith(b"sec-websocket-key")
        )
        accept = base64.b64encode(hashlib.sha1(key + GUID.encode()).digest())
        conn.sendall(
            b"HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Accept: " + accept + b"\r\n\r\n"
        )
        buf, message = rest, b""
        while True:
            while len(buf) < 2:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
            fin, opcode = buf[0] & 0x80, buf[0] & 0x0F
            length, offset = buf[1] & 0x7F, 2
            if length == 126:
                offset = 4
            elif length == 127:
                offset = 10
            while len(buf) < offset + 4:
                buf += conn.recv(65536)
            if length == 126:
                length = struct.unpack(">H", buf[2:4])[0]
            elif length == 127:
                length = struct.unpack(">Q", buf[2:10])[0]
            mask = buf[offset : offset + 4]
            while len(buf) < offset + 4 + length:
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
            payload = bytes(b ^ mask[i % 4] for i, b in enumerate(buf[offset + 4 : offset + 4 + length]))
            buf = buf[offset + 4 + length :]
            if opcode == 8:  # close
                conn.close()
                return
            if opcode in (0, 1):
                message += payload
                if fin:
                    self.ops.append(json.loads(message))
                    message = b""

    def close(self) -> None:
        self.sock.close()
