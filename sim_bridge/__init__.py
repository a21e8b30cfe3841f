"""sim_bridge: the vehicle.  The paper's model (eq. 1, 2), a GPS with
time-varying delay, and a MAVLink endpoint that answers like PX4 SITL."""
