"""Running blocking work off the executor thread and awaiting it from a coroutine callback.

A service or action callback declared `async` awaits the Future; the worker thread completes it
and wakes the executor. (The SingleThreadedExecutor then resumes the callback; the
EventsExecutor of this rclpy did not run action goals at all, so it is not used.)
"""

from __future__ import annotations

import threading

from rclpy.task import Future


def offload(executor, fn, *args) -> Future:
    """fn(*args) in a new daemon thread; its result (or exception) lands in the Future."""
    fut = Future(executor=executor)

    def run() -> None:
        try:
            fut.set_result(fn(*args))
        except BaseException as e:  # noqa: BLE001 - handed to the awaiting callback
            fut.set_exception(e)
        executor.wake()

    threading.Thread(target=run, name="rci-worker", daemon=True).start()
    return fut
