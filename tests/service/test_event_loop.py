"""A store that accepts connections and never answers must stall only the requests that wait on it."""

import concurrent.futures
import socket
import threading
import time

import httpx

from tests.service.conftest import Service


class BlackHole:
    """A TCP server on 127.0.0.1 that accepts every connection and never answers (a black-holed Redis)."""

    def __init__(self):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = f"redis://127.0.0.1:{self.server.getsockname()[1]}/0"
        self.connections: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                connection, _ = self.server.accept()
            except OSError:  # closed
                return
            self.connections.append(connection)

    def close(self) -> None:
        """Close everything: the clients waiting on it get a reset at once."""
        self.server.close()
        for connection in self.connections:
            connection.close()


def test_a_black_holed_store_does_not_stall_the_event_loop(tmp_path):
    hole = BlackHole()
    service = Service(tmp_path / "service", redis_url=hole.url)
    pool = concurrent.futures.ThreadPoolExecutor(4)
    try:
        with httpx.Client(base_url=service.url, timeout=2) as probe:
            assert probe.get("/healthz").status_code == 200  # the connection is open before the store is asked
            status = [
                pool.submit(httpx.get, f"{service.url}/scenes/{i:020x}", timeout=60) for i in range(4)
            ]  # each waits on the store: Redis's socket_timeout is 5 s
            deadline = time.monotonic() + 10
            while not hole.connections:
                assert time.monotonic() < deadline, "the status calls never reached the store"
                time.sleep(0.01)
            time.sleep(0.2)
            for _ in range(5):
                started = time.monotonic()
                try:
                    answer = probe.get("/healthz")
                except httpx.TimeoutException:
                    answer = None
                took_s = time.monotonic() - started
                assert answer is not None and answer.status_code == 200 and took_s < 0.1, (
                    f"/healthz took {took_s:.3f} s"
                )
                time.sleep(0.05)
            assert not any(f.done() for f in status), "the store answered: nothing waited on it"
        hole.close()
        answers = [f.result() for f in status]
        assert {(a.status_code, a.json()["code"]) for a in answers} == {(503, "store_unavailable")}
    finally:
        hole.close()
        pool.shutdown(wait=False, cancel_futures=True)
        service.stop()
