"""The simulated FR3 tabletop on franky-sim (MuJoCo): objects with named parts, cameras, scans.

Import :mod:`robot_io.sim.world` etc. directly; this package stays light so that
``import robot_io`` does not pull in MuJoCo.
"""
