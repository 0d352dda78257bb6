"""Stable dotted reason codes: every way an object can end other than ``accepted``.

One table, one line of meaning per code. ``docs/data-format.md`` is generated
from it, and a test fails when the source uses a code missing here. Codes are a
public contract: never rename one; add a new one and retire the old.

Prefixes: ``load.*`` (reading the file), ``normalize.*``, ``repair.*``,
``canonicalize.*``, ``filter.<gate>.*`` (quality gates), ``render.*``,
``sample.*``, ``dedup.*`` (exact duplicates, decided when the run ends), ``input.*`` (a folder
entry or manifest line refused before anything runs), ``error.*`` (crashes, timeouts, memory,
endpoint failures: the object is ``failed`` and retried on the next run).

The rule for the kind (stated in full in ``schemas/docs.py``'s ``RULE``): ``failed`` only for
what may succeed on a retry of the same bytes; every defect of the file, or of how it was handed
in, is ``rejected`` (final) with its specific code.
"""

REASONS: dict[str, str] = {
    # --- load -------------------------------------------------------------
    "load.not_found": "the input path does not exist or is not a file (on object storage: no such object, 404)",
    "load.too_large": "the file is larger than load.max_bytes",
    "load.unsupported_format": "the file extension is not a supported mesh format",
    "load.corrupt": "the file could not be parsed as its format",
    "load.empty": "the file parsed but holds no geometry",
    "load.no_triangles": "the file holds only points or lines, no triangles",
    "load.draco_unsupported": "Draco-compressed glTF and no working Draco decoder",
    "load.external_uri": "a glTF buffer or image URI is remote (http/https/data-less) or leaves the asset folder",
    "load.missing_resource": "a glTF buffer or other required companion file is missing",
    "load.too_many_faces": "more triangles than load.max_faces",
    "load.non_finite": "vertex coordinates contain NaN or infinity",
    "load.degenerate": "all triangles have zero area after merging vertices",
    "load.unsupported_primitive": "the glTF's only triangles are TRIANGLE_FAN primitives, which are not decoded",
    "load.unsupported_extension": "the glTF needs a decoder the loader lacks (meshopt, normalized quantized positions)",
    "load.extreme_coordinates": "a vertex coordinate beyond 1e15 in magnitude: extents and areas would overflow",
    "load.checksum_mismatch": "the file's bytes do not hash to the sha256 its manifest gives (a corrupt or wrong copy)",
    "load.unsupported_scheme": "the URI's scheme is not read by this version (it reads local paths, file://, s3://, gs://, hf://), or its client library is not installed",
    # --- input (refused before running: the folder entry or manifest line itself) ---------------
    "input.symlink": "a symlink inside an input folder: not followed, never read",
    "input.special_file": "a FIFO, socket, device or other non-regular file: never read",
    "input.bad_manifest_row": "a manifest line that does not parse, or has an empty or missing uri",
    "input.duplicate_uid": "another manifest line of this run has the same uid (the first one is run)",
    # --- normalize ----------------------------------------------------------
    "normalize.zero_extent": "the bounding box has zero size on every axis",
    # --- repair -------------------------------------------------------------
    "repair.not_configured": "the mesh is not watertight and the repair stage is disabled",
    "repair.failed": "watertight repair produced no surface",
    "repair.not_watertight": "the repaired mesh is still not watertight or not manifold",
    # --- canonicalize -------------------------------------------------------
    "canonicalize.low_confidence": "pose confidence below canonicalize.min_confidence (reject mode)",
    "canonicalize.model_missing": "the configured canonicalizer model (an ONNX file or a model-set member) is missing",
    # --- filters ------------------------------------------------------------
    "filter.geometry.too_many_parts": "more disconnected parts than filter.geometry.max_parts; counted on the loaded file, "
                                      "and asked before the repair when the geometry gate may reject (metric "
                                      "geometry.before_repair = 1)",
    "filter.geometry.scene_like": "many well-separated objects: a scene, not an object",
    "filter.geometry.ground_plane": "a large flat slab under the object (a ground plane); may be decided on the repair "
                                    "before its face budget (metric geometry.before_budget = 1)",
    "filter.geometry.primitive": "a primitive: few axis-aligned faces, a convex polyhedron with few face directions, "
                                 "or a sphere; may be decided before the face budget (metric geometry.before_budget = 1)",
    "filter.geometry.thin_shell": "the shape is only a thin shell (no real volume); when the geometry gate may reject, measured on "
                                  "the repair before its face budget (metric geometry.before_budget = 1)",
    "filter.geometry.degenerate": "tiny or degenerate: too little area or volume",
    "filter.geometry.too_few_voxels": "fewer occupied 128^3 voxels than the generator's token count",
    "filter.vae.fragmented": "the VAE reconstruction falls apart into fragments",
    "filter.vae.far": "the VAE reconstruction is far from the input (Chamfer or IoU)",
    "filter.vlm.low_quality": "the VLM rated the renders below filter.vlm.min_quality",
    "filter.vlm.primitive": "the VLM judged the object a primitive",
    "filter.vlm.ground_plane": "the VLM saw a ground plane",
    "filter.vlm.noisy_scan": "the VLM judged the object a noisy scan",
    "filter.vlm.fragmented": "the VLM judged the object fragmented",
    # --- dedup ---------------------------------------------------------------
    "dedup.exact": "the same file bytes (sha256) as another accepted input, which is kept (engine.dedup)",
    # --- render / sample ----------------------------------------------------
    "render.failed": "the renderer produced no image (no visible geometry)",
    "sample.failed": "surface or SDF sampling failed (no area, or sign test failed)",
    # --- errors (status = failed; retried on the next run) --------------------
    "error.crashed": "the worker died or a stage raised an unexpected exception",
    "error.timeout": "the object ran past engine.object_timeout_s",
    "error.memory": "the object's worker exceeded engine.object_memory_mb",
    "error.vlm_endpoint": "the VLM endpoint failed after retries (object retried next run)",
    "error.lost": "the object's result never reached the sink (a driver or node died)",
    "error.storage": "object storage kept failing (5xx, reset connection, timeout) after retries with backoff",
}


def is_known(code: str) -> bool:
    """True when ``code`` is a documented reason code."""
    return code in REASONS


def status_for(code: str) -> str:
    """Ledger status for a reason code: ``failed`` for ``error.*``, else ``rejected``."""
    return "failed" if code.startswith("error.") else "rejected"
