"""Shared mesh geometry: normalization to the [-1, 1] frame, metrics, point-to-surface distance."""
