"""A Linux pseudo-terminal the emulator answers on (the host opens ``/dev/pts/N``).

Facts from the fact sheet section 5 [tested there]: a new pty starts with ECHO on, so
it is put in raw mode at once; the emulator keeps a slave fd open, because ``read`` on
the master fails with EIO whenever no slave fd is open, and the SDK closes and reopens
the port on every ``setBaudRate``.  A pty ignores the baud rate.

Closing the master (:meth:`PtyTransport.close`) is what unplugging a USB adapter looks
like to the host: ``/dev/pts/N`` disappears and the host's open fd is hung up (reads
return end-of-file, writes and ``tcflush`` fail with EIO); see
:meth:`cadel.hardware.emulator.Emulator.unplug`.
"""

from __future__ import annotations

import errno
import os
import select
import tty

from cadel.errors import BusError


class PtyTransport:
    """Master side of a pty, in raw mode, with the slave held open.

    Attributes
    ----------
    port : str
        The slave device path to hand to the host, e.g. ``/dev/pts/3``.
    """

    def __init__(self) -> None:
        try:
            self._master, self._slave = os.openpty()
            tty.setraw(self._master)
            tty.setraw(self._slave)
            self.port = os.ttyname(self._slave)
        except OSError as err:
            raise BusError(f"could not open a pseudo-terminal for the emulator: {err}") from err
        os.set_blocking(self._master, False)
        self._closed = False

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def fileno(self) -> int:
        """The master fd (for ``select``)."""
        return self._master

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until bytes arrive or ``timeout_s`` passes; True if readable."""
        r, _, _ = select.select([self._master], [], [], max(timeout_s, 0.0))
        return bool(r)

    def read(self) -> bytes:
        """Whatever the host has written (possibly nothing)."""
        try:
            return os.read(self._master, 65536)
        except BlockingIOError:
            return b""
        except OSError as err:
            if err.errno == errno.EIO:  # no slave open; cannot happen while we hold one
                return b""
            raise BusError(f"emulator pty {self.port} read failed: {err}") from err

    def write(self, data: bytes) -> None:
        """Send bytes to the host (all of them)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                select.select([], [self._master], [], 0.01)
                continue
            except OSError as err:
                raise BusError(f"emulator pty {self.port} write failed: {err}") from err
            view = view[n:]

    def close(self) -> None:
        """Close both ends."""
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
