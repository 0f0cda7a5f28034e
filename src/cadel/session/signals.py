"""SIGTERM, SIGHUP and SIGINT as a stop request: a session stops the same way for each."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["STOP_SIGNALS", "stop_on_signals"]


#: Signals that end a session with the controlled stop (with ``handle_signals``; SIGINT
#: too, so that a Ctrl-C cannot interrupt the stop itself).
STOP_SIGNALS: tuple[str, ...] = ("SIGTERM", "SIGHUP", "SIGINT")


@contextlib.contextmanager
def stop_on_signals(event: threading.Event, received: list[str]) -> Iterator[None]:
    """Turn SIGTERM, SIGHUP and SIGINT into a stop request while the block runs.

    Only in the main thread (elsewhere Python cannot install handlers: a no-op).  The
    previous handlers are restored afterwards.  ``received`` collects the signal names.
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old: dict[int, Any] = {}

    def handler(signum: int, frame: Any) -> None:
        received.append(signal.Signals(signum).name)
        event.set()

    for name in STOP_SIGNALS:
        sig = getattr(signal, name, None)
        if sig is not None:
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
