"""Surface and SDF sampling: the BVH distance kernel, pseudo-normal signs, the sampler."""
