"""Model families of the generator: ShapeVAE, coarse DiT, refiner DiT, image encoders."""
