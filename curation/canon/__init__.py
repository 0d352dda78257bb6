"""Pose canonicalization: the features, the stability cue, the ONNX ensemble, and (training/) the toolkit that makes the model."""
