"""test_raises: holds still, then raises in update() after `after` s (a faulty controller)."""

from __future__ import annotations

from .faulty import _Faulty


class Raises(_Faulty):
    name = "test_raises"
    description = "raises in update() after a while (test plugin)"

    def fault(self):
        raise RuntimeError("test_raises: deliberate failure in update()")
