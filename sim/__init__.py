"""sim: a SITL-free MAVLink multicopter emulator that unmodified ground software can fly.

One process hosts N kinematic multicopters, each its own MAVLink 2 system (sysid i, compid 1)
speaking the ArduPilot Copter (default) or PX4 dialect of behaviour over UDP on 127.0.0.1.
This package imports nothing from swarmctl.
"""
