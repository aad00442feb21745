#!/usr/bin/env python3
"""Times libigl's Python bindings assembling the mesh operators, for comparison with
`cargo run -p glatt-core --release --example mesh_assembly_bench`.

Prints one JSON line per operator: mesh, vertices, faces, operator, seconds (best of RUNS), runs.
libigl is NOT a dependency of glatt; install it only to measure, e.g.:

    python3 -m venv /tmp/igl-venv && /tmp/igl-venv/bin/pip install libigl numpy scipy
    /tmp/igl-venv/bin/python scripts/bench-libigl-assembly.py [assets/meshes/beetle.off] [RUNS]
"""
import json
import os
import sys
import time

import igl
import numpy as np


def best_of(runs, f):
    best = float("inf")
    for _ in range(runs):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "assets", "meshes", "beetle.off")
    runs = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    v, f = igl.read_triangle_mesh(path)
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    if np.all(v[:, 2] == v[0, 2]):
        v = np.ascontiguousarray(v[:, :2])
    name = os.path.basename(path)
    ops = [
        ("hessian_energy", lambda: igl.hessian_energy(v, f)),
        ("cotmatrix", lambda: igl.cotmatrix(v, f)),
        ("massmatrix_voronoi", lambda: igl.massmatrix(v, f, igl.MASSMATRIX_TYPE_VORONOI)),
        ("grad", lambda: igl.grad(v, f)),
    ]
    for op, fun in ops:
        s = best_of(runs, fun)
        print(json.dumps({"mesh": name, "vertices": int(v.shape[0]), "faces": int(f.shape[0]),
                          "operator": op, "seconds": round(s, 6), "runs": runs, "library": "libigl " + getattr(igl, "__version__", "?")}))


if __name__ == "__main__":
    main()
