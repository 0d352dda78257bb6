"""The UltraShape-style generator: vector-set VAE, coarse DiT, voxel-anchored refiner DiT.

Reads curation shards through ``schemas/`` only and imports nothing of ``curation``.
"""
