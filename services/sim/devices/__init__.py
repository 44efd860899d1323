"""Byte-level simulated devices, one module per device as in drivers/ (common, p2os, lms200): a Pioneer (P2OS) and a SICK LMS200 on pseudo-terminals.

Theory of operation
-------------------
Each device owns a pseudo-terminal (``os.openpty``, slave in raw mode) and, optionally, a
stable symlink to the slave, like a udev rule would give real hardware. The real drivers open
that path with pyserial and cannot tell the difference. The device reads the master through
``loop.add_reader`` and answers byte for byte in the device's own protocol, reusing the codecs of
:mod:`drivers.p2os.packets` and :mod:`drivers.lms200.telegrams` (those are tested separately
against the manuals' byte vectors, so sharing them does not hide codec bugs).

The world is plugged in through two small interfaces, :class:`BaseBody` (what the Pioneer
needs: take a wheel command, report odometry) and :class:`LaserBody` (a 180-degree range scan).
:class:`KinematicBody` and :class:`FunctionLaser` are tiny stand-ins for tests.

Baud rate: a pty has no line speed, but the host's termios speed is visible from the master
side. A device compares it with its own rate and, when they differ, garbles what it sends and
ignores what it receives, as a real mismatched UART would -- which is what makes the LMS
driver's baud-rate discovery testable.

Fault injection: :meth:`unplug` closes the master (the host sees EIO/hang-up and the symlink
disappears), :meth:`replug` opens a fresh pty behind the same symlink (``power_cycle`` resets the
device as after power-on), :meth:`set_muted` keeps the port but stops answering, :meth:`inject`
writes raw bytes.

Timing: with ``autostream`` the devices stream on their own (SIP every 100 ms; LMS scans paced
by the baud rate, at most 75 Hz). A lock-step simulator sets ``autostream=False`` and calls
:meth:`SimulatedPioneer.send_sip` / :meth:`SimulatedLMS200.send_scan` when its clock says so.
"""


from services.sim.devices.common import BaseBody, Clock, FunctionLaser, KinematicBody, LaserBody, PtyPort
from services.sim.devices.lms200 import LaserStats, SimulatedLMS200
from services.sim.devices.p2os import PioneerStats, SimulatedPioneer

__all__ = ["BaseBody", "Clock", "FunctionLaser", "KinematicBody", "LaserBody", "PtyPort",
           "LaserStats", "SimulatedLMS200", "PioneerStats", "SimulatedPioneer"]
