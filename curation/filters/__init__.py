"""Keep/reject decisions: each filter splits ``score`` (measure) from ``decide`` (threshold)."""
