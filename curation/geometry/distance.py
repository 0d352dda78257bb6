"""The one wrapper of Open3D's Embree ``RaycastingScene``: scenes, distances, inside tests, rays.

Every stage that asks a triangle mesh for distances or rays builds its scene here (repair's quality
metrics and face budget, the VAE filter's inside test, the SDF's signs and large-mesh exact band,
the renderer). Open3D is imported on first use (it is slow to import).

Exact distances have two engines: this Embree closest-point query (float32, no build beyond Embree's
own BVH: the cheaper one for a few queries against a large mesh) and the compiled tree of
:mod:`curation.sampling.bvh` (float64, seeded: ~2-3x faster per point, for the SDF's ~1 M band
queries; bench/bench_sampling.py ``--distance`` times both on both workloads). No third engine: a ring
search over centroid buckets does not pay (30 K points against armadillo repaired at 256 / 512 / 1024 without
the face budget: 0.65 / 0.98 / 1.84 CPU-s against Embree's 0.26 / 0.79 / 4.01; with the budget, the funnel's
default, Embree serves anyway).
"""

import numpy as np


def o3d():
    """The ``open3d`` module, imported lazily."""
    import open3d

    return open3d


def tensor(points: np.ndarray):
    """(k, 3) or (k, 6) points / rays as an Open3D float32 tensor (a contiguous float32 copy if needed)."""
    return o3d().core.Tensor(np.ascontiguousarray(points, np.float32))


def mesh_scene(vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0):
    """An Open3D ``RaycastingScene`` (Embree BVH) of one triangle mesh: vertices (n, 3) stored as float32,
    faces (m, 3) as uint32; n_threads: build threads (0 = all cores, Open3D's default)."""
    o = o3d()
    scene = o.t.geometry.RaycastingScene(nthreads=n_threads)
    scene.add_triangles(o.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    return scene


def surface_distance(points: np.ndarray, vertices: np.ndarray | None = None, faces: np.ndarray | None = None,
                     scene=None, n_threads: int = 1) -> np.ndarray:
    """(k,) float32 exact unsigned distance (float32 arithmetic) from (k, 3) points to the mesh's triangles.

    Pass the mesh (vertices, faces) or a prebuilt :func:`mesh_scene` of it; n_threads: query threads.
    """
    scene = mesh_scene(vertices, faces) if scene is None else scene
    return scene.compute_distance(tensor(points), nthreads=n_threads).numpy()


def inside(points: np.ndarray, vertices: np.ndarray | None = None, faces: np.ndarray | None = None, scene=None,
           n_rays: int = 1, n_threads: int = 1) -> np.ndarray:
    """(k,) bool ray-parity inside test of (k, 3) points (majority of ``n_rays`` rays, Open3D
    ``compute_occupancy``). Pass the mesh (its scene is built on ``n_threads``) or a prebuilt scene."""
    scene = mesh_scene(vertices, faces, n_threads) if scene is None else scene
    return scene.compute_occupancy(tensor(points), nthreads=n_threads, nsamples=n_rays).numpy() > 0.5
