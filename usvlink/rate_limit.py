"""Saying a repeated thing once in a while, with how often it was held back.

One rule for the service's repeated events (a stall said every tick, a refused obstacle re-sent four
times a second) and for the bus's drop notices: the first of a key passes, then at most one per
``every_s`` (the caller's clock), carrying the number held back since the last one that passed.
"""
from __future__ import annotations

from typing import Hashable, Optional


class RepeatLimiter:
    def __init__(self, every_s: float):
        self.every_s = every_s
        self._passed: dict[Hashable, float] = {}  # key -> when one last passed
        self._held: dict[Hashable, int] = {}     # key -> how many held back since

    def admit(self, key: Hashable, now: float) -> Optional[int]:
        """None: hold this one back (counted); else how many were held back before it."""
        last = self._passed.get(key)
        if last is not None and now - last < self.every_s:
            self._held[key] = self._held.get(key, 0) + 1
            return None
        self._passed[key] = now
        return self._held.pop(key, 0)

    def end(self, key: Hashable) -> int:
        """The run of ``key`` is over (something else was said): forget it; how many were held back."""
        self._passed.pop(key, None)
        return self._held.pop(key, 0)

    def held(self) -> dict:
        """Every key with repeats held back and not said yet, and how many (for a last word)."""
        return {k: n for k, n in self._held.items() if n}
