"""Pure control library: the paper's observers and sliding-mode laws.

Everything in this package works in the paper's frame (x north, y west, z up;
body forward-left-up; Euler angles phi, theta, psi in the ZYX order of eq. 1)
and in SI units.  Nothing here imports pymavlink, opens a file, reads a clock
or logs: time is always an argument.
"""
