"""Training and export of the learned pose canonicalizer (see README.md in this folder)."""
