"""The simulated world: Easystar flight model, fake autopilots, fleet, link impairment, scoring."""

# groundstation's __init__ sets MAVLINK20 for pymavlink's mavutil; importing it first makes
# that hold for simlink's modules too, whichever of them is imported first
import groundstation  # noqa: F401
