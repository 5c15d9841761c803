"""Fault injection on the mock's radio link: loss, latency and jitter, duplication, reordering,
link drops. Both directions (what the mock sends and what it receives), seeded.

Settings (:class:`FaultSettings`, also ``planner sitl --loss ...`` and a mission can carry them)::

    FaultSettings(loss=0.2, latency_ms=50, jitter_ms=30, duplicate=0.05, reorder=0.05,
                  drops=((20.0, 5.0),), drop_every_s=None, drop_len_s=5.0, seed=0)

What each does, per UDP datagram (the unit a radio loses; the mock packs several frames, e.g. a
whole arrival bundle, into one datagram, so they are lost or delayed together):

- ``loss``: probability that a datagram is dropped, independently, in each direction.
- ``latency_ms`` / ``jitter_ms``: one-way delay drawn uniformly from ``latency +/- jitter``
  (clamped at 0). With ``keep_order`` (the default, like a serial radio's FIFO) a datagram is
  never delivered before one sent earlier in the same direction, so jitter alone never
  reorders; ``keep_order=False`` lets jitter reorder (netem's behaviour).
- ``duplicate``: probability that a datagram is delivered twice (the copy takes its own delay).
- ``reorder``: probability that a datagram is held back ``reorder_ms`` more (default: twice
  latency + jitter, at least 20 ms) outside the FIFO, so datagrams sent after it overtake it.
- ``drops`` (``(start_s, duration_s)`` pairs, seconds since the link started) and
  ``drop_every_s`` / ``drop_len_s`` / ``drop_first_s`` (periodic): the link is down, nothing
  passes either way, and datagrams in flight when it goes down are lost.
  :meth:`FaultLink.drop_for` starts one now (tests, the soak).

Random draws come from :mod:`sim.rng` streams ``spawn(seed, 7, 0)`` (mock -> client) and
``spawn(seed, 7, 1)`` (client -> mock), a fixed number per datagram, so the same datagrams in
the same order meet the same faults. Delayed datagrams wait in a heap; the server loop sleeps
in ``select`` until :meth:`FaultLink.next_deadline` (no busy wait) and releases them in
:meth:`FaultLink.poll` / :meth:`FaultLink.due_rx`. What happened is counted in the mock's
counters (``fault_*``).
"""

from __future__ import annotations

import heapq
import math
import socket
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from sim.rng import spawn, uniform
from sim.sitl.server import Addr, Link

FAULT_STREAM = 7  # sim.rng.spawn(seed, 7, direction)
TX, RX = 0, 1


@dataclass(frozen=True)
class FaultSettings:
    """Link faults of the mock (module docstring). All zero / empty: a perfect link."""

    loss: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_ms: float | None = None
    keep_order: bool = True
    drops: tuple[tuple[float, float], ...] = ()
    drop_every_s: float | None = None
    drop_len_s: float = 5.0
    drop_first_s: float | None = None  # first periodic drop (default: drop_every_s)
    directions: str = "both"  # "both", "tx" (mock -> client only) or "rx" (client -> mock)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: must be a probability in 0..1, got {v!r}")
        for name in ("latency_ms", "jitter_ms", "drop_len_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        if self.reorder_ms is not None and not (
            math.isfinite(self.reorder_ms) and self.reorder_ms >= 0
        ):
            raise ValueError(f"reorder_ms: must be >= 0, got {self.reorder_ms!r}")
        if self.drop_every_s is not None and not (
            math.isfinite(self.drop_every_s) and self.drop_every_s > self.drop_len_s
        ):
            raise ValueError(
                f"drop_every_s: must be longer than drop_len_s ({self.drop_len_s:g} s), "
                f"got {self.drop_every_s!r}"
            )
        if self.directions not in ("both", "tx", "rx"):
            raise ValueError(f"directions: one of both, tx, rx; got {self.directions!r}")
        drops = []
        for d in self.drops:
            try:
                start, dur = (float(v) for v in d)
            except (TypeError, ValueError):
                raise ValueError(f"drops: each is (start_s, duration_s), got {d!r}") from None
            if not (math.isfinite(start) and math.isfinite(dur) and start >= 0 and dur > 0):
                raise ValueError(f"drops: start >= 0 and duration > 0 seconds, got {d!r}")
            drops.append((start, dur))
        object.__setattr__(self, "drops", tuple(sorted(drops)))

    @property
    def active(self) -> bool:
        """Any fault at all (a perfect link needs no wrapper)."""
        return bool(
            self.loss
            or self.latency_ms
            or self.jitter_ms
            or self.duplicate
            or self.reorder
            or self.drops
            or self.drop_every_s
        )

    @property
    def hold_ms(self) -> float:
        """Extra delay of a reordered datagram."""
        if self.reorder_ms is not None:
            return self.reorder_ms
        return max(20.0, 2.0 * (self.latency_ms + self.jitter_ms))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["drops"] = [list(x) for x in self.drops]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FaultSettings:
        """From a mission section / JSON. Unknown keys and bad values raise ``ValueError``
        naming the field (the mission parser turns it into a ``UserError``)."""
        known = {f.name for f in fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ValueError(
                f"{extra[0]}: unknown fault setting (known: {', '.join(sorted(known))})"
            )
        kw = dict(d)
        if "drops" in kw:
            kw["drops"] = tuple(tuple(x) for x in kw["drops"] or ())
        return cls(**kw)


@dataclass
class _Dir:
    """One direction's random stream, FIFO horizon and held datagrams."""

    rng: Any
    last_delivery: float = -math.inf
    heap: list[tuple[float, int, bytes, Addr]] = field(default_factory=list)


class FaultLink(Link):
    """A :class:`sim.sitl.server.Link` that applies :class:`FaultSettings` to both directions.

    The mock installs it when built with ``faults=``: ``send`` (mock -> client) and
    :meth:`rx` (the server's ``rx_filter``, client -> mock) drop, delay, duplicate or hold
    back datagrams; held ones come out of :meth:`poll` (sent) and :meth:`due_rx` (handed to the
    autopilot) when due."""

    def __init__(
        self,
        sock: socket.socket | None,
        settings: FaultSettings,
        t0: float = 0.0,
        counters: Any = None,
    ) -> None:
        super().__init__(sock)  # type: ignore[arg-type]
        self.settings = settings
        self.t0 = t0
        self.counters = counters
        self._dirs = (
            _Dir(spawn(settings.seed, FAULT_STREAM, TX)),
            _Dir(spawn(settings.seed, FAULT_STREAM, RX)),
        )
        self._n = 0  # heap tie-breaker: equal times keep their order
        self._extra: list[tuple[float, float]] = []  # drop_for() windows, absolute times
        self.stats = {
            "tx_lost": 0,
            "rx_lost": 0,
            "tx_dropped": 0,  # link down
            "rx_dropped": 0,
            "tx_duplicated": 0,
            "rx_duplicated": 0,
            "tx_reordered": 0,
            "rx_reordered": 0,
            "tx_delayed": 0,
            "rx_delayed": 0,
        }
        self.on = {
            TX: settings.directions in ("both", "tx"),
            RX: settings.directions in ("both", "rx"),
        }

    # ------------------------------------------------------------------------------ drops

    def drop_for(self, duration_s: float, now: float) -> None:
        """Take the link down from ``now`` for ``duration_s`` seconds."""
        self._extra.append((now, now + float(duration_s)))

    def down(self, now: float) -> bool:
        """Is the link down (a drop window) at ``now``?"""
        s = self.settings
        t = now - self.t0
        for start, dur in s.drops:
            if start <= t < start + dur:
                return True
            if start > t:
                break
        if s.drop_every_s:
            first = s.drop_every_s if s.drop_first_s is None else s.drop_first_s
            if t >= first and (t - first) % s.drop_every_s < s.drop_len_s:
                return True
        for a, b in self._extra:
            if a <= now < b:
                return True
        return False

    # ------------------------------------------------------------------------------ core

    def _count(self, key: str) -> None:
        self.stats[key] += 1
        c = self.counters
        if c is not None:
            name = "fault_" + key
            setattr(c, name, getattr(c, name) + 1)

    def _schedule(self, d: int, data: bytes, addr: Addr, now: float) -> list[bytes]:
        """Decide one datagram's fate; returns it if it goes out at once, else [] (held or
        lost). Five draws per datagram, always, so streams stay aligned."""
        s = self.settings
        st = self._dirs[d]
        rng = st.rng
        u_loss, u_delay, u_dup, u_reord, u_delay2 = (
            uniform(rng),
            uniform(rng),
            uniform(rng),
            uniform(rng),
            uniform(rng),
        )
        tag = "tx_" if d == TX else "rx_"
        if self.down(now):
            self._count(tag + "dropped")
            return []
        if u_loss < s.loss:
            self._count(tag + "lost")
            return []
        copies = [u_delay]
        if u_dup < s.duplicate:
            self._count(tag + "duplicated")
            copies.append(u_delay2)
        reordered = u_reord < s.reorder
        out: list[bytes] = []
        for i, u in enumerate(copies):
            delay = max(0.0, s.latency_ms + (2.0 * u - 1.0) * s.jitter_ms) / 1000.0
            t = now + delay
            if reordered and i == 0:
                self._count(tag + "reordered")
                t += s.hold_ms / 1000.0  # outside the FIFO: later datagrams overtake it
            elif s.keep_order:
                t = max(t, st.last_delivery)
                st.last_delivery = t
            if t <= now and not st.heap:
                out.append(data)  # nothing waiting ahead of it: no reason to hold it
                continue
            self._count(tag + "delayed")
            self._n += 1
            heapq.heappush(st.heap, (t, self._n, data, addr))
        return out

    def _due(self, d: int, now: float) -> list[tuple[bytes, Addr]]:
        heap = self._dirs[d].heap
        out = []
        while heap and heap[0][0] <= now:
            _t, _n, data, addr = heapq.heappop(heap)
            if self.down(now):  # in flight when the link went down: lost
                self._count(("tx_" if d == TX else "rx_") + "dropped")
                continue
            out.append((data, addr))
        return out

    # ------------------------------------------------------------------------------ Link API

    def send(self, data: bytes, addr: Addr, now: float) -> None:
        if not self.on[TX]:
            super().send(data, addr, now)
            return
        for b in self._schedule(TX, data, addr, now):
            super().send(b, addr, now)

    def poll(self, now: float) -> None:
        for data, addr in self._due(TX, now):
            super().send(data, addr, now)

    def rx(self, data: bytes, addr: Addr, now: float) -> bytes | None:
        """The server's ``rx_filter``: the datagram now, or None (lost or held for later)."""
        if not self.on[RX]:
            return data
        out = self._schedule(RX, data, addr, now)
        if not out:
            return None
        if len(out) == 2:  # duplicated with no delay: the copy follows at once
            self._n += 1
            heapq.heappush(self._dirs[RX].heap, (now, self._n, data, addr))
        return out[0]

    def due_rx(self, now: float) -> list[tuple[bytes, Addr]]:
        return self._due(RX, now)

    def next_deadline(self) -> float:
        t = math.inf
        for st in self._dirs:
            if st.heap:
                t = min(t, st.heap[0][0])
        return t

    def pending(self) -> int:
        """Datagrams held in either direction."""
        return sum(len(st.heap) for st in self._dirs)


def parse_drops(items: Iterable[str]) -> tuple[tuple[float, float], ...]:
    """``START:DURATION`` strings (seconds) -> drop windows (for ``planner sitl --drop``)."""
    out = []
    for it in items:
        a, sep, b = str(it).partition(":")
        try:
            if not sep:
                raise ValueError
            out.append((float(a), float(b)))
        except ValueError:
            raise ValueError(f"--drop: expected START:DURATION in seconds, got {it!r}") from None
    return tuple(out)
