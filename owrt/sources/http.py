"""HTTP under every network source: one injected client, an on-disk cache, retries, offline mode.

Only validated payloads are cached, so a corrupt or truncated answer is never served twice.
"""

from __future__ import annotations

import email.utils
import hashlib
import logging
import math
import random
import socket
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx

import owrt
from owrt.errors import SourceDataError, SourceUnavailableError

log = logging.getLogger(__name__)
USER_AGENT = f"owrt/{owrt.__version__} (open-world radio twin; python-httpx)"
RETRY_STATUS = {429, 500, 502, 503, 504}


class Fetcher:
    """GET/POST with a raw-response cache, exponential backoff with jitter, and Retry-After.

    ``client`` is the injected ``httpx.Client``, left as it is: requests name owrt in their
    User-Agent unless its own does. ``cache_dir`` holds raw responses (diskcache); ``offline``
    answers from the cache only. ``progress(message)`` hears about each download. A context
    manager: closing closes the cache and the client only if the fetcher made it.
    """

    def __init__(
        self,
        client: httpx.Client | None = None,
        cache_dir: str | Path | None = None,
        *,
        offline: bool = False,
        retries: int = 4,
        backoff_s: float = 0.5,
        max_backoff_s: float = 30.0,
        max_concurrency: int = 4,
        progress: Callable[[str], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self._owns_client = client is None
        self.client = client or httpx.Client(
            timeout=httpx.Timeout(30.0, connect=10.0), follow_redirects=True, headers={"User-Agent": USER_AGENT}
        )
        self.cache = None
        if cache_dir is not None:
            import diskcache

            self.cache = diskcache.Cache(str(cache_dir))
        self.offline = offline
        self.retries = retries
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.max_concurrency = max_concurrency
        self.progress = progress
        self.sleep = sleep

    def close(self) -> None:
        """Close the cache, and the client if this fetcher made it."""
        if self.cache is not None:
            self.cache.close()
        if self._owns_client:
            self.client.close()

    def __enter__(self) -> Fetcher:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    @staticmethod
    def _key(method: str, url: str, data: bytes | None) -> str:
        return f"{method} {url} {hashlib.sha256(data or b'').hexdigest()}"

    def fetch(self, source: str, url: str, *, data: bytes | None = None, validate: Callable[[bytes], None]) -> bytes:
        """The validated body of ``url`` (POST when ``data`` is given), from the cache when there.

        Transient failures (timeouts, connection errors, 429, 5xx, a payload ``validate``
        rejects) are retried; what remains is a :class:`SourceUnavailableError` or
        :class:`SourceDataError` naming ``source``.
        """
        method = "POST" if data is not None else "GET"
        key = self._key(method, url, data)
        if self.cache is not None and key in self.cache:
            return self.cache[key]
        if self.offline:
            raise SourceUnavailableError(source, f"offline, and not in the cache: {method} {url}")
        last: Exception | None = None
        for attempt in range(self.retries + 1):
            if attempt:
                self.sleep(self._delay(attempt, last))
            try:
                if self.progress:
                    self.progress(f"{source}: {method} {url}" + (f" (retry {attempt})" if attempt else ""))
                response = self.client.request(method, url, content=data, headers=self._headers())
            except httpx.TransportError as exc:  # timeouts, refused connections, truncated bodies
                if _unresolvable(exc):  # no name service (no network): trying again will not help
                    raise SourceUnavailableError(
                        source, f"{method} {url}: host not found ({exc})", retryable=True
                    ) from exc
                last = exc
                log.info("%s: %s %s failed: %s", source, method, url, exc)
                continue
            if response.status_code in RETRY_STATUS:
                last = _RetryAfter(response)
                continue
            if response.status_code >= 400:
                raise SourceUnavailableError(
                    source, f"{method} {url} answered HTTP {response.status_code}", retryable=False
                )
            body = response.content
            try:
                validate(body)
            except (SourceDataError, SourceUnavailableError) as exc:
                last = exc
                log.info("%s: rejected the answer of %s: %s", source, url, exc)
                continue
            if self.cache is not None:
                self.cache[key] = body
            return body
        if isinstance(last, SourceDataError):
            raise SourceDataError(source, f"{url}: {last} (after {self.retries + 1} tries)") from last
        raise SourceUnavailableError(
            source, f"{method} {url} failed after {self.retries + 1} tries: {last}", retryable=True
        ) from last

    def fetch_many(self, source: str, urls: list[str], *, validate: Callable[[bytes], None]) -> list[bytes]:
        """Several GETs with at most ``max_concurrency`` in flight; results in the order of ``urls``."""

        def one(url: str) -> bytes:
            try:
                return self.fetch(source, url, validate=validate)
            finally:
                if self.cache is not None:
                    self.cache.close()  # this thread's connection: diskcache keeps one per thread

        with ThreadPoolExecutor(max_workers=max(1, min(self.max_concurrency, len(urls)))) as pool:
            return list(pool.map(one, urls))

    def _headers(self) -> dict[str, str] | None:
        """A User-Agent naming owrt for this request, where the client's own does not."""
        return None if "owrt" in self.client.headers.get("User-Agent", "") else {"User-Agent": USER_AGENT}

    def _delay(self, attempt: int, last: Exception | None) -> float:
        delay = min(self.max_backoff_s, self.backoff_s * 2 ** (attempt - 1)) * (0.5 + random.random())
        if isinstance(last, _RetryAfter) and last.seconds is not None:
            delay = max(delay, min(last.seconds, self.max_backoff_s))
        return delay


def _unresolvable(exc: BaseException | None) -> bool:
    """Whether a transport error comes from a failed host name lookup."""
    while exc is not None:
        if isinstance(exc, socket.gaierror):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


class _RetryAfter(Exception):
    """A 429 or 5xx answer, with the seconds its Retry-After header asks for."""

    def __init__(self, response: httpx.Response):
        super().__init__(f"HTTP {response.status_code}")
        self.seconds = _retry_after_s(response.headers.get("Retry-After"))


def _retry_after_s(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta seconds or an HTTP date); None when absent or malformed."""
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            moment = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):  # not a date either: fall back to our own backoff
            return None
        seconds = moment.timestamp() - time.time() if moment.tzinfo else None
    return None if seconds is None or not math.isfinite(seconds) else max(0.0, seconds)
