"""Simulators of real devices' own protocols, for the drivers' tests and benchmarks without the hardware.

- :mod:`~sim_sources.devices.trigno`: a Delsys Trigno Control Utility (SDK command and EMG data sockets);
- :mod:`~sim_sources.devices.glasses`: Tobii Pro Glasses 2 (UDP live data) and Pupil Core (ZMQ/msgpack) gaze.
"""
