"""The ground station: APF collision avoidance for a fleet of MAVLink aircraft (CSSE11-03)."""

import os

# MAVLink 2 everywhere, set once, here, before any module of the package (or simlink, which
# imports this package first) imports pymavlink: mavutil picks its wire protocol when it is
# imported (mavutil.set_dialect: the v20 dialect if 'MAVLINK20' is in the environment, else
# v10), and every connection it opens packs with that choice. setdefault: an explicit
# MAVLINK20 from the user's environment is left as it is.
os.environ.setdefault("MAVLINK20", "1")
