"""Network faults the simulator can put on its UDP link, per direction (states out, commands in).

Loss (random or a burst of the next n), delay with jitter, duplication and reordering. With no
fault set, `active` is False and the server sends and receives directly (no copies).
"""

from __future__ import annotations

import heapq
import random

DIRECTIONS = ("state", "command")


class LinkFaults:
    """The faults of one direction."""

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = random.Random(seed)
        self.loss = 0.0
        self.burst = 0
        self.delay = 0.0  # s
        self.jitter = 0.0  # s, uniform in +-jitter around the delay (never below 0)
        self.duplicate = 0.0
        self.reorder = 0.0
        self._held: bytes | None = None
        self._pending: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.stats = dict.fromkeys(("dropped", "duplicated", "reordered", "delayed"), 0)
        self.active = False

    def _update(self) -> None:
        self.active = bool(self.loss or self.burst or self.delay or self.jitter or self.duplicate
                           or self.reorder or self._held is not None or self._pending)

    def configure(self, *, loss: float | None = None, burst: int | None = None,
                  delay: float | None = None, jitter: float | None = None,
                  duplicate: float | None = None, reorder: float | None = None,
                  seed: int | None = None) -> None:
        for name, value in (("loss", loss), ("duplicate", duplicate), ("reorder", reorder)):
            if value is not None:
                if not 0.0 <= value <= 1.0:
                    raise ValueError(f"{name} rate {value!r} must be within 0..1")
                setattr(self, name, float(value))
        for name, value in (("delay", delay), ("jitter", jitter)):
            if value is not None:
                if not 0.0 <= value <= 10.0:
                    raise ValueError(f"{name} {value!r} s must be within 0..10 s")
                setattr(self, name, float(value))
        if burst is not None:
            if burst < 0:
                raise ValueError(f"burst {burst!r} must be >= 0 cycles")
            self.burst = int(burst)
        if seed is not None:
            self.rng.seed(seed)
        self._update()

    def clear(self) -> None:
        self.loss = self.delay = self.jitter = self.duplicate = self.reorder = 0.0
        self.burst = 0
        self._held = None
        self._pending.clear()
        self._update()

    def submit(self, data, now: float) -> list[bytes]:
        """A datagram enters the link: what leaves it now (delayed ones come from `due`)."""
        rng = self.rng
        if self.burst > 0:
            self.burst -= 1
            self.stats["dropped"] += 1
            self._update()
            return []
        if self.loss and rng.random() < self.loss:
            self.stats["dropped"] += 1
            return []
        data = bytes(data)
        out = [data]
        if self.duplicate and rng.random() < self.duplicate:
            out.append(data)
            self.stats["duplicated"] += 1
        if self._held is not None:
            out.append(self._held)  # the held datagram overtaken by this one
            self._held = None
        elif self.reorder and rng.random() < self.reorder:
            self._held = out.pop(0)
            self.stats["reordered"] += 1
        if self.delay or self.jitter:
            for d in out:
                lag = max(0.0, self.delay + rng.uniform(-self.jitter, self.jitter))
                self._seq += 1
                heapq.heappush(self._pending, (now + lag, self._seq, d))
                self.stats["delayed"] += 1
            out = self.due(now)
        self._update()
        return out

    def next_due(self) -> float:
        return self._pending[0][0] if self._pending else float("inf")

    def due(self, now: float) -> list[bytes]:
        out = []
        while self._pending and self._pending[0][0] <= now:
            out.append(heapq.heappop(self._pending)[2])
        if not self._pending:
            self._update()
        return out


HICCUP_MODES = ("delay", "burst")


class Hiccups:
    """Now and then the state stream stalls for a few ms, as when a state reaches the client late
    (the vendor client then sends its next sample with the same message_id again). Every
    `every` s (uniformly 0.5..1.5 times that) a hiccup of min..max s starts. Mode "delay": no
    state goes out during it and the controller's message_id waits, so the state that ends it
    carries the next id, late (what the vendor's own log shows). Mode "burst": the states are
    held and go out together at its end (a queue on the way), ids unchanged. The controller goes
    on running commands meanwhile."""

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = random.Random(seed)
        self.every = self.min = self.max = 0.0
        self.mode = "delay"
        self.active = False
        self.next_at = 0.0
        self.until = 0.0
        self.held: list[bytes] = []
        self.stats = {"hiccups": 0, "states_held": 0}

    def configure(self, every: float, min_s: float, max_s: float, mode: str,
                  seed: int | None = None) -> None:
        if mode not in HICCUP_MODES:
            raise ValueError(f"mode {mode!r} is not one of {', '.join(HICCUP_MODES)}")
        if every == 0.0:
            self.clear()
            return
        if not 0.01 <= every <= 600.0:
            raise ValueError(f"every {every * 1e3:g} ms must be within 10 ms..600 s (0 = off)")
        if not 0.0 < min_s <= max_s <= 1.0:
            raise ValueError(f"hiccup length {min_s * 1e3:g}..{max_s * 1e3:g} ms must satisfy "
                             "0 < min <= max <= 1000 ms")
        if seed is not None:
            self.rng.seed(seed)
        self.every, self.min, self.max, self.mode = float(every), float(min_s), float(max_s), mode
        self.active = True
        self.next_at = 0.0  # scheduled from the first state

    def clear(self) -> None:
        self.active = False
        self.every = self.min = self.max = 0.0
        self.until = 0.0
        self.held.clear()

    def holding(self, now: float) -> bool:
        """Whether the state of this cycle is held back (starts a hiccup when one is due)."""
        if now < self.until:
            return True
        if self.next_at == 0.0:
            self.next_at = now + self.every * self.rng.uniform(0.5, 1.5)
        if now >= self.next_at:
            self.until = now + self.rng.uniform(self.min, self.max)
            self.next_at = self.until + self.every * self.rng.uniform(0.5, 1.5)
            self.stats["hiccups"] += 1
            return True
        return False


class Faults:
    """Both directions plus the stream pause and the state hiccups."""

    def __init__(self, seed: int = 0) -> None:
        self.state = LinkFaults(seed)
        self.command = LinkFaults(seed + 1)
        self.hiccups = Hiccups(seed + 2)
        self.pause_until = 0.0

    def link(self, direction: str) -> list[LinkFaults]:
        if direction == "both":
            return [self.state, self.command]
        if direction not in DIRECTIONS:
            raise ValueError(f"direction {direction!r} is not 'state', 'command' or 'both'")
        return [getattr(self, direction)]

    def as_dict(self) -> dict:
        out = {}
        for name in DIRECTIONS:
            f = getattr(self, name)
            out[name] = {"loss": f.loss, "burst_remaining": f.burst, "delay_ms": f.delay * 1e3,
                         "jitter_ms": f.jitter * 1e3, "duplicate": f.duplicate,
                         "reorder": f.reorder, **f.stats}
        h = self.hiccups
        out["hiccups"] = {"active": h.active, "every_ms": h.every * 1e3, "min_ms": h.min * 1e3,
                          "max_ms": h.max * 1e3, "mode": h.mode, **h.stats}
        return out
