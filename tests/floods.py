"""Connection floods for the attack tests, each in a process of its own (so that they do not
starve the emulated PLC of the test's process). Loopback only; bounded in time.

``hold_script``: ``n`` connections to ``port``, each sending ``head`` (possibly nothing) and then
holding, reopened as soon as the server closes it, for ``for_s`` seconds; it prints "held" once
``n`` are open."""

from __future__ import annotations

HOLD_SCRIPT = r"""
import socket, sys, threading, time
port, n, stop = int(sys.argv[1]), int(sys.argv[2]), time.monotonic() + float(sys.argv[3])
head = bytes.fromhex(sys.argv[4]) if len(sys.argv) > 4 else b""
opened = [0]
lock = threading.Lock()
def hold():
    while time.monotonic() < stop:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=2) as sock:
                if head:
                    sock.sendall(head)  # never finished
                with lock:
                    opened[0] += 1
                    if opened[0] == n:
                        print("held", flush=True)
                sock.settimeout(0.2)
                while time.monotonic() < stop:
                    try:
                        if not sock.recv(4096):
                            break  # closed by the server: reopen at once
                    except TimeoutError:
                        continue
        except OSError:
            time.sleep(0.01)
threads = [threading.Thread(target=hold, daemon=True) for _ in range(n)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print("opened", opened[0], flush=True)
"""
