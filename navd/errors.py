"""The one root of navd's own exceptions.

Theory of operation
-------------------
Every error navd defines for a value it cannot use (a bad config key, a malformed map, a packet
that fails its checksum, a goal inside a wall, a message that does not decode) derives from
:class:`NavdError`, so a caller that wants "anything navd refused" catches one class. Each of them
also stays a ``ValueError``, as they always were, so existing ``except ValueError`` handlers (the
bus's boundary, the config loader, the CLI) keep catching them unchanged.

Results are not exceptions: a plan that finds no path is a value (``planner.PlanFailure``,
``wavefront.PlanFailure``), returned, not raised.
"""

from __future__ import annotations


class NavdError(Exception):
    """Base of every exception navd raises on purpose."""


class NavdValueError(NavdError, ValueError):
    """A value navd cannot use (the base of the cores', drivers' and services' errors)."""
