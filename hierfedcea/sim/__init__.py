"""The physics-based CEA fleet simulator (work in progress)."""
