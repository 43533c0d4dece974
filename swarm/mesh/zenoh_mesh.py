"""The mesh over eclipse-zenoh: explicit endpoints, liveliness, and a loss/delay knob.

Zenoh callbacks only store what arrived: they run on Zenoh's own threads, and a callback that
calls back into the session or blocks can deadlock or stall every subscription of it; the owner
drains them with ``poll(now)`` on its own loop. With ``limits`` (``swarm.mesh.limits``) every key
is rate-capped inside Zenoh and again here, and the inbox is bounded. The impairment knob drops
and delays received samples with a seeded generator, so lossy software-in-the-loop runs are
reproducible. The session is opened by ``__enter__`` and always closed by ``__exit__`` (an
unclosed session keeps its threads and sockets until the interpreter exits).
"""

from __future__ import annotations

import heapq
import itertools
import json
import os
import random
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from swarm.errors import ConfigError, MeshError, MessageError
from swarm.mesh.clock import offset_estimate
from swarm.mesh.limits import IngressLimits, IngressMeter
from swarm.mesh.signed import NONCE_BYTES, Signer, Verifier, unchecked_body


@dataclass(frozen=True)
class Impairment:
    """Per received message: dropped with probability ``loss``, else delayed."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class FileConfig:
    """A JSON5 config file whose endpoints are replaced (e.g. a second operator process on a
    bundle's config: its own listen port, the same certificate and ACL)."""

    path: str | Path
    listen: list[str] | None = None
    connect: list[str] | None = None


LEASE_MS = 2000  # chosen by benchmarks/lease_loss.py on a link with real random packet loss:
# at 1000 ms the lease expired at 40-50 % loss (2 flaps in 30 s at 50 %, each a transport torn
# down and re-dialed through TCP's SYN backoff: 5-6 s without data); at 2000 ms none through
# 50 % (longest gap 0.7 s). A silent peer still goes (liveliness DELETE) within about 2 s; the
# agents' behaviour follows staleness (1 s), not liveliness.


def peer_config(listen: list[str], connect: list[str], lease_ms: int = LEASE_MS,
                multicast: bool = False, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A peer-mode config with explicit endpoints, a 2 s lease and scouting off: multicast
    (unless asked) and gossip, whose autoconnect would otherwise link any peer that another
    names (measured on eclipse-zenoh 1.10: with links A-B and B-C only, A got 20 of 20 of C's
    puts with gossip on, 0 with it off). Every link a node needs is in ``connect``."""
    cfg: dict[str, Any] = {
        "mode": "peer",
        "listen": {"endpoints": listen},
        # each pair is dialed from one side (swarm.field.fleet.zenoh_config): a restarted node
        # waits for the others to dial it again, so their tries are at most 1 s apart (Zenoh's
        # default backs off to 4 s)
        "connect": {"endpoints": connect, "retry": {"period_init_ms": 250,
                                                    "period_max_ms": 1000,
                                                    "period_increase_factor": 2}},
        "scouting": {"multicast": {"enabled": multicast}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}},
    }
    if extra:
        _merge(cfg, extra)
    return cfg


def _merge(a: dict[str, Any], b: dict[str, Any]) -> None:
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(a.get(k), dict):
            _merge(a[k], v)
        else:
            a[k] = v


def _endpoints(cfg: zenoh.Config, what: str) -> str:
    try:
        return ", ".join(json.loads(cfg.get_json(f"{what}/endpoints"))) or "none"
    except Exception:  # an unusual config shape: the error text still names the cause
        return "?"


class DeferredQueries:
    """Queries waiting for an answer from their owner's thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queries: list[Any] = []

    def put(self, query: Any) -> None:
        with self._lock:
            self._queries.append(query)

    def take(self) -> list[Any]:
        with self._lock:
            out, self._queries = self._queries, []
        return out


class ZenohMesh:
    """One Zenoh session: publish bytes, subscribe into an inbox, liveliness in and out."""

    def __init__(self, config: dict[str, Any] | str | Path | FileConfig,
                 impairment: Impairment | None = None,
                 limits: IngressLimits | None = None) -> None:
        self._override: dict[str, list[str]] = {}
        if isinstance(config, FileConfig):
            self._override = {k: v for k, v in (("listen", config.listen),
                                                ("connect", config.connect)) if v}
            config = config.path
        self.config = config
        self.imp = impairment or Impairment()
        self._rng = random.Random(self.imp.seed)
        self._lock = threading.Lock()
        self._inbox: list[tuple[float, int, str, bytes]] = []
        self._events: list[tuple[str, bool]] = []  # (key, alive)
        self._order = itertools.count()
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._tokens: list[Any] = []
        self.session = None
        self.received = 0
        self.dropped_by_impairment = 0
        self.limits = limits
        self._blocked: frozenset[str] = frozenset()
        self.meter = IngressMeter(limits) if limits is not None else None
        # with mTLS: answers are signed with our certificate, and answers we get are checked
        # (swarm.mesh.signed); refused ones are counted
        self.signer: Signer | None = None
        self.verifier: Verifier | None = None
        self.refused_answers = 0
        self.last_refusal = ""

    def __enter__(self) -> ZenohMesh:
        try:
            if isinstance(self.config, dict):
                cfg = zenoh.Config.from_json5(json.dumps(self.config))
            else:  # a JSON5 file (configs/zenoh/*.json5 or a rendered bundle's)
                cfg = zenoh.Config.from_file(str(self.config))
            for section, endpoints in self._override.items():
                cfg.insert_json5(f"{section}/endpoints", json.dumps(endpoints))
            if self.limits is not None:  # after the file's own downsampling items, if any
                try:
                    items = json.loads(cfg.get_json("downsampling")) or []
                except Exception:  # not in the file
                    items = []
                cfg.insert_json5("downsampling", json.dumps([*items, self.limits.zenoh()]))
        except Exception as exc:  # zenoh raises ZError naming the offending key
            raise ConfigError(str(self.config) if not isinstance(self.config, dict) else "zenoh",
                              f"invalid Zenoh config: {exc}") from None
        self._identity(cfg)
        try:
            self.session = zenoh.open(cfg)
        except Exception as exc:  # zenoh.ZError: an endpoint that cannot be bound or reached
            raise MeshError(f"cannot open the Zenoh session (listen {_endpoints(cfg, 'listen')}"
                            f", connect {_endpoints(cfg, 'connect')}): {exc}") from None
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _identity(self, cfg: zenoh.Config) -> None:
        """Our signer and verifier from the config's TLS section (none without mTLS)."""
        try:
            t = json.loads(cfg.get_json("transport/link/tls")) or {}
        except Exception:  # no TLS section
            return
        cert, key, ca = (t.get(k) for k in ("listen_certificate", "listen_private_key",
                                            "root_ca_certificate"))
        if cert and key and ca:
            self.signer, self.verifier = Signer(cert, key), Verifier(ca)

    def close(self) -> None:
        if self.session is None:
            return
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # already gone with the session
                pass
        for t in self._tokens:
            try:
                t.undeclare()
            except Exception:
                pass
        self._subs.clear()
        self._tokens.clear()
        self.session.close()
        self.session = None

    # ------------------------------------------------------------------ out
    def put(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key,
                                                 congestion_control=zenoh.CongestionControl.DROP)
            self._pubs[key] = pub
        pub.put(payload)

    def declare_alive(self, key: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(key))

    # ------------------------------------------------------------------ in
    def subscribe(self, key_expr: str, impaired: bool = True) -> None:
        def on_sample(sample) -> None:
            now = time.monotonic()
            key = str(sample.key_expr)
            data = sample.payload.to_bytes()
            with self._lock:
                self.received += 1
                if self.meter is not None and not self.meter.admit(key, now, len(self._inbox)):
                    return
                if key in self._blocked:  # an impaired (partitioned) source
                    self.dropped_by_impairment += 1
                    return
                delay = 0.0
                if impaired:
                    if self.imp.loss > 0 and self._rng.random() < self.imp.loss:
                        self.dropped_by_impairment += 1
                        return
                    delay = max(0.0, self.imp.delay_ms + self._rng.gauss(0.0, self.imp.jitter_ms)
                                if self.imp.jitter_ms else self.imp.delay_ms) / 1000.0
                heapq.heappush(self._inbox, (now + delay, next(self._order), key, data))

        self._subs.append(self.session.declare_subscriber(key_expr, on_sample))

    def watch_alive(self, key_expr: str) -> None:
        def on_token(sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            with self._lock:
                self._events.append((str(sample.key_expr), alive))

        self._subs.append(self.session.liveliness().declare_subscriber(key_expr, on_token,
                                                                        history=True))

    def reply(self, query: Any, key: str, body: bytes) -> None:
        """Answer a query on key with body, sealed with our certificate under mTLS."""
        nonce = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(key, self.signer.seal(key, nonce, body) if self.signer else body)

    def _accepted(self, key: str, nonce: bytes, payload: bytes, agent: int | None
                  ) -> bytes | None:
        """An answer's body, or None (counted) when the verifier refuses it."""
        if self.verifier is None:  # no identities on this mesh: nothing to check
            return unchecked_body(payload)
        try:
            return self.verifier.open(key, nonce, payload, agent)
        except MessageError as exc:
            self.refused_answers += 1
            self.last_refusal = str(exc)
            return None

    def ask(self, key: str, agent: int | None = None, timeout_s: float = 1.0
            ) -> tuple[bytes, float] | None:
        """Query key; the first answer that passes the check (signed by the certificate of
        ``agent`` under mTLS) and its receive time (time.monotonic()), or None. Every answer is
        looked at (no consolidation): a forged one must not hide the real one."""
        nonce = os.urandom(NONCE_BYTES)
        for r in self.session.get(key, payload=nonce, timeout=timeout_s,
                                  consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is None:
                continue
            body = self._accepted(key, nonce, r.ok.payload.to_bytes(), agent)
            if body is not None:
                return body, time.monotonic()
        return None

    def serve_clock(self, key: str, clock) -> None:
        """Answer queries on key with our clock reading (8-byte float, seconds; sealed under
        mTLS)."""
        def on_query(query) -> None:
            self.reply(query, key, struct.pack("<d", clock()))

        self._subs.append(self.session.declare_queryable(key, on_query))

    def serve_deferred(self, key: str) -> DeferredQueries:
        """Queries on key are queued and answered later by their owner from its own thread
        (``DeferredQueries.take``, then ``mesh.reply(query, key, payload)``), never in the
        callback."""
        pending = DeferredQueries()
        self._subs.append(self.session.declare_queryable(key, pending.put))
        return pending

    def clock_offset(self, key: str, clock, samples: int = 5, timeout_s: float = 1.0,
                     agent: int | None = None) -> tuple[float, float, float] | None:
        """NTP-style offset of the clock served on key relative to ``clock``: (offset, its
        jitter, round trip median), seconds, from the exchanges with the shortest round trips
        (``swarm.mesh.clock.offset_estimate``); None if nobody answered (under mTLS only
        answers signed by ``agent``'s certificate count)."""
        exchanges = []
        for _ in range(samples):
            t0 = clock()
            got = self.ask(key, agent, timeout_s)
            if got is None or len(got[0]) != 8:
                continue
            t3 = clock()
            (t1,) = struct.unpack("<d", got[0])
            exchanges.append((t0, t1, t3))
        return offset_estimate(exchanges) if exchanges else None

    def poll(self, now: float | None = None) -> list[tuple[str, bytes]]:
        """Messages whose (impaired) delivery time has come, oldest first."""
        now = time.monotonic() if now is None else now
        out = []
        with self._lock:
            while self._inbox and self._inbox[0][0] <= now:
                _, _, key, data = heapq.heappop(self._inbox)
                out.append((key, data))
        return out

    def impair(self, impairment: Impairment, blocked: set[str] | frozenset[str] = frozenset()
               ) -> None:
        """Change the impairment of impaired subscriptions, and drop every sample on the keys
        ``blocked`` (fault injection: a burst, a partition)."""
        with self._lock:
            self.imp = impairment
            self._rng = random.Random(impairment.seed)
            self._blocked = frozenset(blocked)

    def ingress(self, now: float | None = None) -> tuple[int, list[str]]:
        """(messages dropped by the ingress limits so far, sources at their cap now)."""
        if self.meter is None:
            return 0, []
        now = time.monotonic() if now is None else now
        with self._lock:
            return self.meter.dropped(), self.meter.flooding(now)

    def alive_events(self) -> list[tuple[str, bool]]:
        with self._lock:
            ev, self._events = self._events, []
        return ev
