"""Reading the inputs: what counts as an input, ids and URIs, the mesh loader and its checks."""
