"""``stand``: the joint-PD stand (the foundation's controller in the WBC's seat; agent/stand.py)."""
from __future__ import annotations

from ...common.controllers import ControllerSpec, register

SPEC = register(ControllerSpec("stand", help="joint-PD stand, no plan half"))
