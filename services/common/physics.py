"""Physical constants shared by every core (one definition each)."""

from __future__ import annotations

G = 9.80665
"""[m/s²] standard gravity (CGPM 1901). The paper's appendix uses 9.81: its own parameters keep that value."""
