"""Constants and paths every layer shares (planners, lab, calibration import them from here)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent      # the checkout: protocols/, data/, .cache/
GRAVITY = 9.81                                     # standard gravity used by every model [m/s²]
#: every object position of a task lies within ±this of the robot's base, on both axes [m]: a
#: lab table is 2–3 m across and the arms reach ~1–1.5 m (the ANYpulator 0.96 m, the UR5
#: 1.45 m along their kinematic chains); a start of 50 m, or of 1e300 m, is a typo
WORKSPACE_M = 5.0
