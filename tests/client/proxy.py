"""A tiny TCP proxy on loopback, in front of a real server, that breaks chosen connections the way networks do.

Each connection carries one request: the proxy adds `Connection: close` to it, so the server closes after its
answer and the client opens a new connection for the next request. A rule is (predicate on the request head,
action) and fires once, on the first connection whose head matches:

  ("cut_request", n)       forward the head and n bytes of the body (n a float: that fraction of the body),
                           then close both sides (a dropped upload);
  ("drop_response", None)  forward the whole request, wait for the server's answer, close the client's side
                           without passing it on (the server acted; the client never hears);
  ("cut_response_after", marker)  pass the answer until the end of the SSE event holding marker, then close;
  ("reply", raw)           read the whole request and answer raw bytes without asking the server.

Everything the proxy saw is in `log`: one dict per connection (head, rule, and what it did).
"""
from __future__ import annotations

import socket
import threading


class Proxy:
    def __init__(self, upstream_port: int, rules: list | None = None):
        self.upstream = ("127.0.0.1", upstream_port)
        self.rules = [[pred, action, arg, False] for pred, (action, arg) in (rules or [])]
        self.log: list[dict] = []
        self._lock = threading.Lock()
        self._sock = socket.create_server(("127.0.0.1", 0))
        self.port = self._sock.getsockname()[1]
        self._stop = False
        self._threads: list[threading.Thread] = []
        t = threading.Thread(target=self._accept, daemon=True)
        t.start()
        self._threads.append(t)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        self._stop = True
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def heads(self, starting: bytes) -> list[dict]:
        """Log entries whose request line starts with `starting` (e.g. b"POST /v1/bakes")."""
        with self._lock:
            return [e for e in self.log if e["head"].startswith(starting)]

    # ------------------------------------------------------------------------------------------ internals
    def _accept(self) -> None:
        while not self._stop:
            try:
                client, _ = self._sock.accept()
            except OSError:
                return
            t = threading.Thread(target=self._serve, args=(client,), daemon=True)
            t.start()

    def _pick(self, head: bytes):
        with self._lock:
            for rule in self.rules:
                pred, action, arg, fired = rule
                if not fired and pred(head):
                    rule[3] = True
                    return action, arg
        return None, None

    def _serve(self, client: socket.socket) -> None:
        entry = {"head": b"", "action": None}
        upstream = None
        try:
            data = b""
            while b"\r\n\r\n" not in data:
                chunk = client.recv(65536)
                if not chunk:
                    return
                data += chunk
            end = data.index(b"\r\n\r\n")
            head, body = data[:end], data[end + 4:]
            entry["head"] = head
            headers = {}
            for line in head.split(b"\r\n")[1:]:
                name, _, value = line.partition(b":")
                headers[name.strip().lower()] = value.strip()
            entry["headers"] = headers
            length = int(headers.get(b"content-length", b"0") or 0)
            entry["content_length"] = length
            action, arg = self._pick(head)
            entry["action"] = action
            with self._lock:
                self.log.append(entry)
            kept = [line for line in head.split(b"\r\n") if not line.lower().startswith(b"connection:")]
            forward_head = b"\r\n".join(kept) + b"\r\nConnection: close\r\n\r\n"

            if action == "reply":
                while len(body) < length:
                    chunk = client.recv(65536)
                    if not chunk:
                        break
                    body += chunk
                client.sendall(arg)
                return

            upstream = socket.create_connection(self.upstream)
            if action == "cut_request":
                # forward the head and `arg` bytes of the body (a float: that fraction of it), then hang up
                arg = int(length * arg) if isinstance(arg, float) else arg
                sent = min(len(body), arg)
                upstream.sendall(forward_head + body[:sent])
                while sent < arg:
                    chunk = client.recv(min(65536, arg - sent))
                    if not chunk:
                        break
                    upstream.sendall(chunk)
                    sent += len(chunk)
                entry["cut_at"] = sent
                return

            upstream.sendall(forward_head + body)
            pump = threading.Thread(target=self._pump, args=(client, upstream), daemon=True)
            pump.start()
            if action == "drop_response":
                answer = upstream.recv(65536)
                entry["swallowed"] = answer.split(b"\r\n", 1)[0]
                return
            seen = b""
            while True:
                chunk = upstream.recv(65536)
                if not chunk:
                    return
                if action == "cut_response_after":
                    seen += chunk
                    at = seen.find(arg)
                    if at >= 0 and seen.find(b"\n\n", at) >= 0:
                        stop = seen.find(b"\n\n", at) + 2
                        client.sendall(chunk[:len(chunk) - (len(seen) - stop)])
                        entry["cut_at"] = stop
                        return
                client.sendall(chunk)
        except OSError as exc:
            entry["error"] = repr(exc)
        finally:
            for s in (client, upstream):
                if s is not None:
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    s.close()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        """The rest of the request body, client to server."""
        try:
            while True:
                chunk = src.recv(65536)
                if not chunk:
                    break
                dst.sendall(chunk)
        except OSError:
            pass
