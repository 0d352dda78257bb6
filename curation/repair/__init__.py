"""The watertight sparse-voxel repair: crossings, the brick field, the surface, its topology check, the face budget."""
