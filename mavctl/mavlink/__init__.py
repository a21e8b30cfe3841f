"""The MAVLink edge of mavctl: connection strings, the session, TIMESYNC,
message encoding and decoding, telemetry logs.

Nothing here knows about sliding surfaces: the control library gets paper-frame
numbers and seconds, and gives back attitudes, thrusts and torques.
"""

import os

# pymavlink picks MAVLink 1 unless told before it is first imported (SPEC.md 4).
os.environ.setdefault("MAVLINK20", "1")
