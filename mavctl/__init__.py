"""mavctl: a MAVLink offboard client flying a dual-observer NFTSMC cascade.

`mavctl.control` is the pure control library (no sockets, files or clocks);
everything else is the edge around it.
"""

__version__ = "0.1.0"
