"""Typed errors of the MAVLink edge.  str() of each is one line for the user."""

from __future__ import annotations


class MavlinkError(Exception):
    """Base of every error raised by mavctl.mavlink."""


class ConnectionStringError(MavlinkError, ValueError):
    """A --connect string that no transport understands."""


class LinkError(MavlinkError):
    """The transport could not be opened (port in use, no such device...)."""


class NoHeartbeat(MavlinkError):
    """No autopilot HEARTBEAT arrived within the timeout."""


class LinkLost(MavlinkError):
    """The vehicle's HEARTBEAT stopped during a session."""


class DecodeError(MavlinkError, ValueError):
    """A received message carries a value we cannot use (names message and field)."""


class ControllerFault(MavlinkError):
    """A setpoint could not be formed (non-finite output, exception in a law)."""


class CommandRefused(MavlinkError):
    """The vehicle answered a COMMAND_LONG with something other than ACCEPTED,
    or did not answer at all.  Carries the result and the vehicle's reason."""

    def __init__(self, command: str, result: str, reason: str = ""):
        self.command, self.result, self.reason = command, result, reason
        why = f": {reason}" if reason else ""
        super().__init__(f"{command} refused by the vehicle ({result}){why}")


class SessionError(MavlinkError):
    """A session step failed (no position, vehicle unhealthy, ...)."""
