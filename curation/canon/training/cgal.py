"""A held-out set of real figures and animals: CGAL's example meshes (Debian ``libcgal-demo``) -> canonical PLY.

    python -m curation.canon.training.cgal --data-tar DATA.tar.gz --out DIR [--open-bottom 0.03]

Where the meshes come from (no download at run time; Debian ships them):

    apt-get download libcgal-demo && dpkg -x libcgal-demo_*.deb /tmp/cgal
    # -> /tmp/cgal/usr/share/doc/libcgal-dev/data.tar.gz (data/meshes/*.off)

Why: the learned canonicalizer is chosen on held-out Sweet Home 3D files (90, five of them figures or animals)
and procedural shapes, and a candidate can be better on both while turning scanned figures and animals
upside down. This set is real figures, animals, busts and statues, for the
selection rule to read beside them. It is never trained on, and it is not the evaluation corpus: the CGAL
armadillo and bunny (in the corpus as other files of the same scans) are left out.

``POSES`` gives, for each file, the file-frame direction of its up and of its front (None: no defined front,
up only), read off orthographic views of its surface samples (front, side, top); files whose pose the views
did not settle (a raptor mid-stride, a lion's head cut at a slant, a hand, a mushroom, a helmet) are not in it.
Two files stand on a base or on four feet in a frame tilted against it (the guardian lion's plinth by 18 deg,
the diplodocus's feet by 11 deg: every method put them on their base, 18 and 11 deg from the file axis):
``LEVEL`` ones get as up the normal of the convex-hull facet below their surface centroid (the ground they stand
on), the front projected square to it. The rearing elephant keeps its file up (31 deg from the rest pose the
methods choose; that is the artist's up).
Each mesh is turned so that up is +Y and front +Z (the canonical frame) and written as ``NAME.ply``;
``poses.json`` in OUT lists the files with no front (``validate --folder DIR --split all`` reads it).
``--open-bottom F`` opens each mesh's base (``procedural.open_bottom``, as the training augmentation does): the
judge set of the open-base cue.
"""

import argparse
import json
import sys
import tarfile
from pathlib import Path

import numpy as np
import trimesh

from curation.canon.training import procedural

X, Y, Z = np.eye(3)
# name -> (up, front or None), file frame
POSES: dict[str, tuple[np.ndarray, np.ndarray | None]] = {
    "bear": (Y, None),                 # a sitting teddy bear, symmetric front and back from its outline
    "bull": (Y, -X),
    "camel": (Y, Z),
    "cow": (Y, X),
    "diplodocus": (Y, X),
    "elephant": (Y, None),             # trunk raised, head turned: no clean front axis
    "elk": (Y, None),                  # a wooden pull-toy elk on wheels, axles not axis-aligned
    "homer": (Y, Z),
    "man": (Z, None),                  # lying along Z in the file (head at +Z); mid-stride with the torso turned
                                       # (toes towards +Y, the body's mirror plane about 24 deg off): up only
    "mannequin-devil": (Z, -Y),        # a horned head lying face down (-Y), crown at +Z
    "pig": (-Y, -Z),                   # lies on its back in the file: legs and ears at +Y (read on renders)
    "triceratops": (Y, X),
    "ChineseDragon-10kv": (Y, Z),      # a sitting guardian lion statue
    "nefertiti": (Y, Z),               # a face relief (open at the back)
    "cactus": (Y, None),
    "head": (Y, -X),                   # a head and neck in profile
}
LEVEL = {"ChineseDragon-10kv", "diplodocus"}


def ground_up(v: np.ndarray, f: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The inward normal of the convex-hull facet that a ray from the surface centroid along -up leaves through
    (the plane the object stands on when up is roughly up)."""
    from scipy.spatial import ConvexHull

    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    c = (area[:, None] * tri.mean(1)).sum(0) / area.sum()
    eq = ConvexHull(v).equations                                   # outward n . x + d <= 0 inside
    nd = eq[:, :3] @ -up
    t = np.where(nd > 1e-9, -(eq[:, :3] @ c + eq[:, 3]) / np.maximum(nd, 1e-9), np.inf)
    return -eq[int(np.argmin(t)), :3]


def canonical_rotation(up: np.ndarray, front: np.ndarray | None) -> np.ndarray:
    """The proper rotation R with R @ up = +Y and R @ front = +Z, up unit; front is made square to up (front
    None: the file axis most orthogonal to up)."""
    if front is None:
        front = min((Z, X, Y), key=lambda a: abs(a @ up))
    front = front - (front @ up) * up
    front = front / np.linalg.norm(front)
    side = np.cross(up, front)                    # +X = Y x Z
    r = np.stack([side, up, front])               # rows: the file directions that become X, Y, Z
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    return r


def extract(data_tar: Path, out: Path, bottom: float = 0.0) -> int:
    out.mkdir(parents=True, exist_ok=True)
    written = 0
    with tarfile.open(data_tar) as tf:
        for name, (up, front) in POSES.items():
            member = tf.getmember(f"data/meshes/{name}.off")
            text = tf.extractfile(member).read()
            m = trimesh.load(trimesh.util.wrap_as_stream(text), file_type="off", force="mesh", process=False)
            v, f = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
            if not len(f):
                print(f"skip {name}: no triangles")
                continue
            if name in LEVEL:
                up = ground_up(v, f, up)          # canonical_rotation makes the front square to it
            r = canonical_rotation(up, front)
            v = v @ r.T
            if bottom > 0:
                f = procedural.open_bottom(v, f, bottom)
            trimesh.Trimesh(v, f, process=False).export(out / f"{name}.ply")
            written += 1
    (out / "poses.json").write_text(json.dumps(
        {"source": "Debian libcgal-demo data.tar.gz, data/meshes", "frame": "+Y up, +Z front",
         "no_front": sorted(n for n, (_, fr) in POSES.items() if fr is None)}, indent=1) + "\n")
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-tar", required=True, help="usr/share/doc/libcgal-dev/data.tar.gz of libcgal-demo")
    ap.add_argument("--out", required=True)
    ap.add_argument("--open-bottom", type=float, default=0.0,
                    help="> 0: remove the faces lying entirely in this lowest fraction of each mesh's height (the "
                         "open-base judge set: 0.03)")
    a = ap.parse_args(argv)
    print(f"wrote {extract(Path(a.data_tar), Path(a.out), a.open_bottom)} canonical meshes to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
