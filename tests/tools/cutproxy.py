#!/usr/bin/env python3
"""cutproxy.py - a TCP proxy that cuts the network on cue, for florarch's object-storage tests.

Usage: cutproxy.py LISTEN_PORT TARGET_PORT CUE [--lose-answer]

Forwards 127.0.0.1:LISTEN_PORT to 127.0.0.1:TARGET_PORT. When a request from a client holds
the bytes CUE (say, `PUT /bucket/prefix/_archive_log/00000000000000000003.json`), every
connection is closed at once and the port stops listening: what a client sees when the
network goes away in the middle of a commit. Prints "ready" when listening and "cut" when cut.

With --lose-answer the first request holding CUE reaches the server, which carries it out,
but its answer is replaced by a 500 (and that connection closed): what a client sees when a
server fails after it stored an object, or an answer is lost. Everything else goes through.
Prints "lost" when it has replaced the answer.
"""
import socket
import sys
import threading

listen_port, target_port, cue = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3].encode()
lose_answer = "--lose-answer" in sys.argv[4:]
LOST_BODY = b"<Error><Code>InternalError</Code><Message>We encountered an internal error.</Message></Error>"
LOST = (b"HTTP/1.1 500 Internal Server Error\r\nContent-Type: application/xml\r\n"
        b"Content-Length: %d\r\nConnection: close\r\n\r\n" % len(LOST_BODY)) + LOST_BODY
lost_once = threading.Event()
server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
server.bind(("127.0.0.1", listen_port))
server.listen(64)
open_sockets = []
cut = threading.Event()
lock = threading.Lock()


def cut_now():
    with lock:
        if cut.is_set():
            return
        cut.set()
        for s in open_sockets:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        try:
            server.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        server.close()
    print("cut", flush=True)


def pipe(src, dst, watch, cued):
    """Forwards src to dst; `watch`: src is the client. `cued` is set on this connection
    once the request holding CUE went upstream (--lose-answer): its answer is replaced."""
    seen = b""
    try:
        while not cut.is_set():
            data = src.recv(65536)
            if not data:
                break
            if watch:
                seen = (seen + data)[-(len(cue) + 65536):]
                if cue in seen and not lose_answer:
                    cut_now()
                    return
                if cue in seen and not lost_once.is_set():
                    lost_once.set()
                    cued.set()
            elif cued.is_set():
                dst.sendall(LOST)
                print("lost", flush=True)
                break
            dst.sendall(data)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            try:
                s.close()
            except OSError:
                pass


print("ready", flush=True)
while not cut.is_set():
    try:
        client, _ = server.accept()
    except OSError:
        break
    upstream = socket.create_connection(("127.0.0.1", target_port))
    with lock:
        open_sockets.extend([client, upstream])
    cued = threading.Event()
    threading.Thread(target=pipe, args=(client, upstream, True, cued), daemon=True).start()
    threading.Thread(target=pipe, args=(upstream, client, False, cued), daemon=True).start()
cut.wait()
