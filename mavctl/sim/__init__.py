"""The simulated world, pure: the plant of eq. 1/2 with motor lag
(`model`), its sensors (`sensors`), the link's delay lines (`link`) and their
composition (`world`).  No sockets, clocks or files: time is an argument and
every random draw comes from a generator passed in.

Both the in-process flights (`mavctl.inprocess`) and the MAVLink vehicle
(`sim_bridge`) step this one world.
"""
