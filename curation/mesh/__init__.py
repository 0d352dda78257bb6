"""The geometry core: pure functions on numpy arrays (no Ray, no global state)."""
