"""The operator's presence for tests: a thread that keeps ``POST /presence`` going on the e-stop
listener, as the dashboard does (docs/service.md, "The operator's presence").

    with PresenceKeeper(st.listener_url, TOKEN) as keeper:
        sid = st.post("/api/sweeps", {..., "unattended": False}).json()["id"]
        ...
        keeper.stop()   # the operator walks away: the rig e-stops within the bound

A script that starts an attended sweep over REST does exactly this loop.
"""

from __future__ import annotations

import threading
import time

import httpx


class PresenceKeeper:
    def __init__(self, listener_url: str, token: str, period_s: float = 0.2):
        self.url = f"{listener_url}/presence"
        self.headers = {"Authorization": f"Bearer {token}"}
        self.period_s = period_s
        self.counted = 0
        self.refused: list[dict] = []
        self.last_ok: float | None = None  # monotonic time of the last counted message
        self.oks: list[float] = []  # every counted message's answer, monotonic
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="presence-keeper", daemon=True)

    @classmethod
    def for_service(cls, api_url: str, token: str, **kw) -> "PresenceKeeper":
        """A keeper for the service at ``api_url``, on the listener its health names; started."""
        port = httpx.get(f"{api_url}/api/health", timeout=10).json()["estop_listener"]["port"]
        return cls(f"http://127.0.0.1:{port}", token, **kw).start()

    def start(self) -> "PresenceKeeper":
        self._thread.start()
        # the first counted message: the chain is running before the test starts a sweep
        deadline = time.monotonic() + 10
        while self.counted == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.counted == 0:
            raise RuntimeError(f"no presence message was counted within 10 s: {self.refused[-3:]}")
        return self

    def _loop(self) -> None:
        nonce = None
        with httpx.Client(timeout=1.0) as client:
            while not self._stop.is_set():
                try:
                    r = client.post(self.url, params={"nonce": nonce} if nonce else None, headers=self.headers)
                    body = r.json()
                    nonce = body.get("next")
                    if r.status_code == 200 and body.get("counted"):
                        self.counted += 1
                        self.last_ok = time.monotonic()
                        self.oks.append(self.last_ok)
                    elif r.status_code != 200:
                        self.refused.append(body)
                except (httpx.HTTPError, ValueError):
                    nonce = None  # a lost answer: start a new chain
                self._stop.wait(self.period_s)

    def last_before(self, t: float) -> float:
        """The last counted message's answer before ``t`` (0.0: none)."""
        return max((x for x in self.oks if x < t), default=0.0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def __enter__(self) -> "PresenceKeeper":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
