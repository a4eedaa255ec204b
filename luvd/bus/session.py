"""Zenoh sessions and the bridges between Zenoh threads and asyncio.

zenoh-python is synchronous and runs callbacks on its own threads. Every
bridge here hands samples to the event loop with ``call_soon_threadsafe``
into a *bounded* queue, because a default Python-callback subscriber queues
without limit and a slow consumer would grow memory until the OOM killer
takes the daemon. Two policies exist: ``ring`` keeps the newest items (live
viewers, inference) and ``block`` makes the Zenoh thread wait (storage: no
sample may be lost, so back-pressure reaches the publisher instead).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

import zenoh
import zenoh.ext

from luvd.bus.identity import expiry_warnings
from luvd.config import ZenohConfig
from luvd.errors import RigUnreachable
from luvd.runtime.resource import AsyncResource

log = logging.getLogger(__name__)

T = TypeVar("T")
Policy = Literal["ring", "block"]

#: How long a client session waits for the daemon (or router) when the rig
#: file says "forever" for the daemon's own connections: a robot should get
#: an error it can act on, not a silent hang.
CLIENT_CONNECT_TIMEOUT_MS = 1000
#: A client's shared-memory pool (Zenoh's default): labels, requests and
#: predictions fit many times over, and every client process commits its pool.
CLIENT_SHARED_MEMORY_MIB = 16


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Translate our typed settings into a Zenoh config, scouting off by default."""
    z = zenoh.Config()

    def put(key: str, value: Any) -> None:
        z.insert_json5(key, json.dumps(value))

    put("mode", cfg.mode)
    put("scouting/multicast/enabled", cfg.multicast_scouting)
    put("listen/endpoints", cfg.listen)
    put("connect/endpoints", cfg.connect)
    put("transport/shared_memory/enabled", cfg.shared_memory)
    put("transport/shared_memory/transport_optimization/pool_size", cfg.shared_memory_mib << 20)
    put("transport/link/tx/lease", cfg.lease_ms)
    if cfg.mode != "router":
        put("connect/timeout_ms", cfg.connect_timeout_ms)
    if cfg.mode == "client":
        # Redial a restarted daemon within a second: Zenoh's default backoff
        # grows to 4 s, and a robot asking in that gap hears nobody.
        put("connect/retry", {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2})
    if cfg.tls is not None:
        tls = cfg.tls
        put("transport/link/tls/root_ca_certificate", tls.root_ca)
        if tls.certificate:
            put("transport/link/tls/listen_certificate", tls.certificate)
            put("transport/link/tls/connect_certificate", tls.certificate)
        if tls.private_key:
            put("transport/link/tls/listen_private_key", tls.private_key)
            put("transport/link/tls/connect_private_key", tls.private_key)
        put("transport/link/tls/enable_mtls", tls.mtls)
    return z


def finite_connect(cfg: ZenohConfig) -> ZenohConfig:
    """``cfg``, its "wait forever" for a router (``connect_timeout_ms = -1``) made one try of :data:`CLIENT_CONNECT_TIMEOUT_MS`."""
    if cfg.connect_timeout_ms >= 0:
        return cfg
    return cfg.model_copy(update={"connect_timeout_ms": CLIENT_CONNECT_TIMEOUT_MS})


def client_config(daemon: ZenohConfig) -> ZenohConfig:
    """Settings for a client of the rig: a Zenoh client of wherever the daemon listens.

    A rig file describes the daemon's side; clients that are handed the same
    file (``luvd capture --config rig.toml``) should reach the daemon without
    a second file, and must not listen on the daemon's port themselves.
    They are Zenoh *clients*, not peers: a peer that listens nowhere is only
    heard by the peer it dialled, because peers do not forward for other
    peers, so two labellers would never see each other's tokens or labels.
    The daemon's session (or a router) routes between its clients.
    """
    # "Forever" is for the daemon's own session, never a client's: a client
    # must fail with a reason it can act on, whoever's rig file it was handed.
    client = finite_connect(daemon).model_copy(update={"shared_memory_mib": CLIENT_SHARED_MEMORY_MIB})
    if daemon.connect and not daemon.listen:
        return client
    return client.model_copy(
        update={"mode": "client", "listen": [], "connect": list(daemon.listen) or list(daemon.connect)}
    )


@contextlib.asynccontextmanager
async def reaching(cfg: ZenohConfig, *, timeout: float | None = None, retry_s: float = 0.5) -> AsyncIterator[Bus]:
    """A Bus opened as soon as the daemon (or router) it dials answers.

    A Zenoh client cannot open a session while nothing listens where it
    connects, and long-running clients (labellers, storage) may well start
    before the daemon: systemd ordering is no promise that the daemon is
    listening yet. So keep trying, saying so once; ``timeout`` (seconds)
    bounds the wait, ``None`` waits until cancelled. Once open, a client
    session reconnects by itself when the daemon restarts.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    warned = False
    while True:
        bus = Bus(cfg)
        try:
            await bus.__aenter__()
            break
        except RigUnreachable as exc:
            if deadline is not None and time.monotonic() + retry_s > deadline:
                raise
            if not warned:
                log.warning("%s; retrying every %.1f s", exc, retry_s)
                warned = True
            await asyncio.sleep(retry_s)  # retry pacing, not synchronisation
    try:
        yield bus
    finally:
        await bus.close()


class Payload(bytes):
    """A sample's bytes, copied out of Zenoh's buffers; ``to_bytes()`` as on ZBytes.

    ``to_bytes()`` returns the object itself: it already is bytes, and a
    second copy of a pair costs milliseconds.
    """

    def to_bytes(self) -> bytes:
        return self


@dataclass(frozen=True, slots=True)
class Message:
    """A received sample, detached from Zenoh.

    Large payloads on one host travel through shared memory, and a sample
    held in a queue can see its buffer reused: the bytes are copied out the
    moment the sample arrives, so what a consumer decodes is what was sent.
    """

    key_expr: str
    payload: Payload
    kind: zenoh.SampleKind

    @classmethod
    def of(cls, sample: zenoh.Sample) -> Message:
        return cls(str(sample.key_expr), Payload(sample.payload.to_bytes()), sample.kind)


class Inbox(Generic[T]):
    """A bounded queue fed from Zenoh threads and drained by the event loop."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        capacity: int,
        policy: Policy,
        convert: Callable[[Any], T] | None = None,
    ) -> None:
        self._convert = convert
        self._loop = loop
        self._items: deque[T] = deque()
        self._capacity = capacity
        self._policy = policy
        self._waiter: asyncio.Future[None] | None = None
        self._space = asyncio.Semaphore(capacity) if policy == "block" else None
        self.dropped = 0
        self.closed = False

    @property
    def blocking(self) -> bool:
        return self._space is not None

    # -- Zenoh thread side -------------------------------------------------
    def feed(self, item: Any) -> None:
        if self.closed:
            return
        if self._convert is not None:
            item = self._convert(item)
        if self._space is not None:
            # Wait for room on the Zenoh thread: back-pressure, never loss.
            fut = asyncio.run_coroutine_threadsafe(self._space.acquire(), self._loop)
            try:
                fut.result()
            except RuntimeError:  # loop closed while we waited
                return
        try:
            self._loop.call_soon_threadsafe(self._push, item)
        except RuntimeError:
            pass  # the loop is gone: the process is shutting down

    # -- event loop side ---------------------------------------------------
    def _push(self, item: T) -> None:
        if self.closed:
            return
        if self._space is None and len(self._items) >= self._capacity:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def close(self) -> None:
        self.closed = True
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def get(self) -> T:
        while not self._items:
            if self.closed:
                raise StopAsyncIteration
            self._waiter = self._loop.create_future()
            await self._waiter
        item = self._items.popleft()
        if self._space is not None:
            self._space.release()
        return item

    def get_nowait(self) -> T | None:
        if not self._items:
            return None
        item = self._items.popleft()
        if self._space is not None:
            self._space.release()
        return item

    def __aiter__(self) -> AsyncIterator[T]:
        return self

    async def __anext__(self) -> T:
        return await self.get()


class Bus(AsyncResource):
    """One Zenoh session, opened and closed as an async context manager.

    A session with Python-callback subscribers that is never closed hangs the
    interpreter at exit, so everything declared through a Bus is undeclared
    and the session closed on the way out, error or not.
    """

    def __init__(self, cfg: ZenohConfig) -> None:
        self.cfg = cfg
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._inboxes: list[Inbox[Any]] = []
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the bus is not open")
        return self._session

    async def open(self) -> None:
        """Open the session; a client told to wait forever tries in bounded steps, so it can be stopped while it waits.

        Zenoh's own wait runs in a thread that nothing can cancel, and a
        process does not exit while one runs: a SIGTERM would go unheeded for
        as long as the router stays unreachable.
        """
        self._loop = asyncio.get_running_loop()
        forever = self.cfg.mode == "client" and self.cfg.connect_timeout_ms < 0
        cfg = finite_connect(self.cfg) if forever else self.cfg
        waiting = False
        while True:
            t0 = time.monotonic()
            try:
                self._session = await asyncio.to_thread(zenoh.open, zenoh_config(cfg))
                return
            except zenoh.ZError as exc:
                if self.cfg.mode != "client":
                    raise
                unreachable = self._unreachable(exc)
            if not forever or not self.cfg.connect:
                raise unreachable
            if not waiting:
                log.warning("%s; waiting for it (connect_timeout_ms = -1)", unreachable)
                waiting = True
            # Zenoh usually takes the whole try to give up; if it gave up at once, do not spin.
            await asyncio.sleep(max(0.0, CLIENT_CONNECT_TIMEOUT_MS / 1000 - (time.monotonic() - t0)))

    def _unreachable(self, exc: zenoh.ZError) -> RigUnreachable:
        """Why a client could not connect, with what may be wrong with its TLS identity."""
        where = ", ".join(self.cfg.connect) or "(no connect endpoints)"
        hints = "is the luvd daemon (or the Zenoh router) running and reachable?"
        if any(endpoint.startswith("tls/") for endpoint in self.cfg.connect):
            hints += " For TLS: is root_ca the rig's CA, and this party's certificate signed by it and still valid?"
            hints += "".join(f" Note: {w}." for w in expiry_warnings(self.cfg.tls))
        return RigUnreachable(f"nothing answers at {where}: {hints} ({exc})")

    async def close(self) -> None:
        for inbox in self._inboxes:
            inbox.close()
        declared, self._declared = self._declared, []
        session, self._session = self._session, None
        if session is None:
            return

        def shutdown() -> None:
            for entity in reversed(declared):
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            session.close()

        await asyncio.to_thread(shutdown)

    def _inbox(self, capacity: int, policy: Policy, convert: Callable[[Any], Any] | None = None) -> Inbox[Any]:
        assert self._loop is not None
        inbox: Inbox[Any] = Inbox(self._loop, capacity, policy, convert)
        self._inboxes.append(inbox)
        return inbox

    def subscribe(self, key: str, *, capacity: int = 8, policy: Policy = "ring") -> Inbox[Message]:
        inbox = self._inbox(capacity, policy, Message.of)
        self._declared.append(self.session.declare_subscriber(key, _handler(inbox)))
        return inbox

    def queryable(self, key: str, *, capacity: int = 1024) -> Inbox[zenoh.Query]:
        # Queries are tiny and every one must be answered, so the inbox is
        # generous and overflow is handled by the scheduler (QUEUE_FULL), not here.
        inbox = self._inbox(capacity, "ring")
        self._declared.append(self.session.declare_queryable(key, _handler(inbox)))
        return inbox

    def advanced_subscriber(
        self, key: str, callback: Callable[[zenoh.Sample], Any], *, history: bool = True
    ) -> zenoh.ext.AdvancedSubscriber[None]:
        """A subscriber that, with ``history``, first asks every advanced publisher's cache.

        ``callback`` runs on the Zenoh network thread (``indirect=False``),
        for live samples and cached ones alike. That is the only way a slow
        consumer slows the publisher down: zenoh-python's default thread hop
        queues without bound in front of Python. So the callback must return
        within seconds (Zenoh closes a link whose BLOCK sample waits longer
        than ``wait_before_close``, 5 s): wait a little for room, then let go.
        """
        sub = zenoh.ext.declare_advanced_subscriber(
            self.session,
            key,
            zenoh.handlers.Callback(callback, indirect=False),
            # Late publishers too: a labeller that (re)joins after us, through a
            # restarted router say, still has its cache asked for what it kept.
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True) if history else None,
        )
        self._declared.append(sub)
        return sub

    def retaining_publisher(
        self,
        *,
        limit: int,
        max_bytes: int,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        priority: zenoh.Priority = zenoh.Priority.DATA,
    ) -> RetainingPublisher:
        """A :class:`RetainingPublisher` on this session, undeclared when the bus closes."""
        pub = RetainingPublisher(
            self.session, limit=limit, max_bytes=max_bytes, congestion=congestion, priority=priority
        )
        self._declared.append(pub)
        return pub

    async def fetch_retained(self, key: str, *, timeout: float) -> list[Message]:
        """The samples that advanced publishers on ``key`` (wildcards allowed) still cache.

        Their caches answer on ``<key>/@adv/...`` with samples on ``<key>``,
        which does not match the query's key expression, so the query must
        accept any reply key. One sample per matching :class:`RetainingPublisher`
        entry, copied out at once.
        """
        loop = asyncio.get_running_loop()
        finished: asyncio.Future[None] = loop.create_future()
        found: list[Message] = []

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                found.append(Message.of(reply.ok))  # on Zenoh's thread; list.append is atomic

        def finish() -> None:
            if not finished.done():
                finished.set_result(None)

        def done() -> None:
            with contextlib.suppress(RuntimeError):  # the loop has gone away
                loop.call_soon_threadsafe(finish)

        self.session.get(
            f"{key}/@adv/**",
            zenoh.handlers.Callback(on_reply, done, indirect=False),
            timeout=timeout,
            accept_replies=zenoh.ReplyKeyExpr.ANY,
        )
        await finished
        return list(found)

    def liveliness_subscriber(self, key: str, *, capacity: int = 4096) -> Inbox[Message]:
        """Liveliness events on ``key``: PUT when a token appears, DELETE when it goes.

        With history, the tokens already there arrive first as PUTs. The
        inbox is generous: losing a DELETE would leave a dead worker listed
        as alive (and, for labellers, its pairs unlabelled), and token
        events are rare and tiny. ``@``-chunks are verbatim in Zenoh: a
        wildcard never matches one, so name them in ``key``.
        """
        inbox = self._inbox(capacity, "ring", Message.of)
        self._declared.append(
            self.session.liveliness().declare_subscriber(
                key, zenoh.handlers.Callback(inbox.feed, indirect=False), history=True
            )
        )
        return inbox

    def liveliness_token(self, key: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def publisher(
        self,
        key: str,
        *,
        priority: zenoh.Priority = zenoh.Priority.DATA,
        express: bool = False,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.DROP,
    ) -> zenoh.Publisher:
        pub = self.session.declare_publisher(key, priority=priority, express=express, congestion_control=congestion)
        self._declared.append(pub)
        return pub

    async def put(self, key: str, payload: bytes, **qos: Any) -> None:
        """Publish off the event loop: a large frame on a slow link can block."""
        session = self.session
        await asyncio.to_thread(session.put, key, payload, **qos)

    async def put_control(self, key: str, payload: bytes) -> None:
        """Publish a control message (a status): REAL_TIME and express, so it
        skips batching and passes the pairs queued on the same link."""
        await self.put(key, payload, priority=zenoh.Priority.REAL_TIME, express=True)

    async def get(
        self,
        selector: str,
        payload: bytes | None = None,
        *,
        timeout: float,
        first: Callable[[zenoh.Reply], bool] | None = None,
    ) -> list[zenoh.Reply]:
        """A query, answered by every matching queryable within ``timeout``.

        With ``first``, return as soon as a reply satisfies it, without
        waiting for the query to be finalised (one message hop less). That
        needs consolidation off: Zenoh's default (``Latest`` for a plain key)
        holds every reply back until the query is finalised, so ``first``
        would never see one early.
        Queries are control traffic: REAL_TIME priority and express, so they
        skip batching and overtake frames on a busy link (replies inherit
        the query's QoS).
        """
        loop = asyncio.get_running_loop()
        finished: asyncio.Future[None] = loop.create_future()
        replies: list[zenoh.Reply] = []

        def done() -> None:
            if not finished.done():
                finished.set_result(None)

        def wake() -> None:
            try:
                loop.call_soon_threadsafe(done)
            except RuntimeError:
                pass  # the loop has gone away

        def on_reply(reply: zenoh.Reply) -> None:
            replies.append(reply)  # on Zenoh's thread; list.append is atomic
            if first is not None and first(reply):
                wake()

        self.session.get(
            selector,
            zenoh.handlers.Callback(on_reply, wake, indirect=False),
            payload=payload,
            timeout=timeout,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            consolidation=zenoh.ConsolidationMode.NONE if first is not None else None,
        )
        await finished
        return list(replies)


@dataclass(frozen=True, slots=True)
class Retained:
    """What a :class:`RetainingPublisher` holds now, and what it let go since it started."""

    count: int
    bytes: int
    limit: int
    max_bytes: int
    first_seq: int | None  # the oldest sample still held
    last_seq: int | None  # the newest sample published
    evicted: int


@dataclass(slots=True)
class _Kept:
    publisher: zenoh.ext.AdvancedPublisher
    size: int
    seq: int


class RetainingPublisher:
    """Publishes each sample on its own key and keeps the newest ones for late subscribers.

    The protocol gives every pair (and every label) its own key, and a Zenoh
    advanced publisher is bound to one key, so each sample gets an advanced
    publisher of its own with a one-sample cache; the newest ``limit``
    samples (at most ``max_bytes`` of payload) keep theirs. An advanced
    subscriber declared with history receives all of them first, and any
    ``get`` on ``<key>/@adv/**`` (with ``accept_replies=ANY``) fetches one.
    Older publishers are undeclared, and their samples are gone.

    Zenoh's miss detection runs per publisher, so with one sample each it has
    nothing to detect: the caller's own sequence numbers (the pairs' ``seq``)
    are what a subscriber checks. It is enabled only because a cache needs
    sequencing, and Zenoh's sequence numbers, unlike timestamps, need no
    timestamping session.

    Thread-safe; :meth:`put` blocks (declaration, and BLOCK congestion), so
    call it off the event loop.
    """

    def __init__(
        self,
        session: zenoh.Session,
        *,
        limit: int,
        max_bytes: int,
        congestion: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
        priority: zenoh.Priority = zenoh.Priority.DATA,
    ) -> None:
        if limit < 1 or max_bytes < 1:
            raise ValueError(f"a retention window needs room for a sample (limit {limit}, max_bytes {max_bytes})")
        self._session = session
        self._congestion = congestion
        self._priority = priority
        self.limit = limit
        self.max_bytes = max_bytes
        self._kept: deque[_Kept] = deque()
        self._bytes = 0
        self._evicted = 0
        self._last_seq: int | None = None
        self._lock = threading.Lock()
        self._closed = False

    def put(self, key: str, payload: bytes, seq: int) -> None:
        """Publish ``payload`` on ``key`` and retain it; ``seq`` is the caller's sequence number.

        The lock covers only the bookkeeping: a BLOCK put can wait for a
        slow subscriber, and :meth:`retained` (the daemon's status) must not
        wait with it.
        """
        if self._closed:
            raise zenoh.ZError("the retaining publisher is undeclared")
        pub = zenoh.ext.declare_advanced_publisher(
            self._session,
            key,
            congestion_control=self._congestion,
            priority=self._priority,
            cache=zenoh.ext.CacheConfig(1),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=None),
        )
        try:
            pub.put(payload)
        except BaseException:
            pub.undeclare()
            raise
        with self._lock:
            if self._closed:
                old = [pub]
            else:
                self._kept.append(_Kept(pub, len(payload), seq))
                self._bytes += len(payload)
                self._last_seq = seq
                old = self._evict()
        for gone in old:
            with contextlib.suppress(zenoh.ZError):
                gone.undeclare()

    def _evict(self) -> list[zenoh.ext.AdvancedPublisher]:
        """Publishers pushed out by the bounds (the newest stays, even alone over ``max_bytes``)."""
        out = []
        while len(self._kept) > 1 and (len(self._kept) > self.limit or self._bytes > self.max_bytes):
            old = self._kept.popleft()
            self._bytes -= old.size
            self._evicted += 1
            out.append(old.publisher)
        return out

    def retained(self) -> Retained:
        with self._lock:
            return Retained(
                count=len(self._kept),
                bytes=self._bytes,
                limit=self.limit,
                max_bytes=self.max_bytes,
                first_seq=self._kept[0].seq if self._kept else None,
                last_seq=self._last_seq,
                evicted=self._evicted,
            )

    def undeclare(self) -> None:
        """Undeclare every publisher still held: their samples are no longer retained."""
        with self._lock:
            self._closed = True
            while self._kept:
                old = self._kept.popleft()
                with contextlib.suppress(zenoh.ZError):
                    old.publisher.undeclare()
            self._bytes = 0


def _handler(inbox: Inbox[Any]) -> zenoh.handlers.Callback[Any]:
    """Zenoh handler feeding ``inbox``.

    A ring inbox only schedules work on the loop, so it runs directly on the
    Zenoh network thread (zenoh's default would add a Python thread hop per
    sample, about a millisecond here). A blocking inbox waits for room, which
    must never stall the network thread, so it keeps zenoh's own thread.
    """
    return zenoh.handlers.Callback(inbox.feed, indirect=inbox.blocking)
