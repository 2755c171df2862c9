"""Constants and paths every layer shares (planners, lab, calibration import them from here)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent      # the checkout: protocols/, data/, .cache/
GRAVITY = 9.81                                     # standard gravity used by every model [m/s²]
