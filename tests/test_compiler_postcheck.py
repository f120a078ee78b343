"""The compiler's closed-and-wound check answers as trimesh does, without importing it."""
import numpy as np
import pytest
import trimesh

from arcpro_geo.compiler.postcheck import edge_pairing


def _trimesh_answer(vertices, faces):
    if not len(faces):
        return False, False
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return mesh.is_watertight, mesh.is_winding_consistent


def _meshes():
    rng = np.random.default_rng(0)
    box = trimesh.creation.box()
    ico = trimesh.creation.icosphere(2)
    two = np.vstack([box.faces, box.faces + len(box.vertices)])  # two closed boxes, one mesh
    yield "box", box.vertices, box.faces
    yield "sphere", ico.vertices, ico.faces
    yield "inside out", box.vertices, box.faces[:, ::-1]
    yield "two solids", np.vstack([box.vertices, box.vertices + 3]), two
    yield "empty", box.vertices, np.zeros((0, 3), dtype=np.int64)
    yield "open", box.vertices, box.faces[:-1]
    yield "a face twice", box.vertices, np.vstack([box.faces, box.faces[:1]])
    yield "a face flipped twice over", box.vertices, np.vstack([box.faces, box.faces[:1, ::-1]])
    yield "one face flipped", box.vertices, np.vstack([box.faces[:1, ::-1], box.faces[1:]])
    shared = np.vstack([box.vertices, box.vertices + [1.0, 1.0, 0.0]])  # two boxes meeting along an edge
    yield "edge shared by four", shared, np.vstack([box.faces, box.faces + len(box.vertices)])
    for k in range(60):
        f = ico.faces.copy()
        kind = k % 4
        if kind == 0:
            f = f[rng.random(len(f)) > 0.02]
        elif kind == 1:
            i = rng.integers(len(f), size=int(rng.integers(1, 4)))
            f[i] = f[i, ::-1]
        elif kind == 2:
            f = np.vstack([f, f[rng.integers(len(f), size=2)]])
        else:
            f = f[rng.permutation(len(f))]
            f = np.roll(f, int(rng.integers(3)), axis=1)  # same triangles, other first vertices
        yield f"sphere variant {k}", ico.vertices, f


@pytest.mark.parametrize("name,vertices,faces", list(_meshes()), ids=lambda v: v if isinstance(v, str) else "")
def test_edge_pairing_is_trimeshs_answer(name, vertices, faces):
    closed, consistent = edge_pairing(faces)
    want_closed, want_consistent = _trimesh_answer(vertices, faces)
    assert closed == want_closed
    if closed:  # the check asks about winding only of a closed mesh
        assert consistent == want_consistent


def test_a_compile_no_longer_imports_trimesh():
    """A building's compile and its checks run without trimesh (a worker process would load it,
    with networkx and scipy, for the watertightness check alone)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from arcpro_geo.compiler import compile_program\n"
            "from arcpro_geo.dsl import Layer, Program, Roof\n"
            "ring = ((0.0, 0.0), (10.0, 0.0), (10.0, 6.0), (4.0, 6.0), (4.0, 9.0), (0.0, 9.0))\n"
            "p = Program(0.0, (Layer('L1', None, 6.0, ring, Roof('gable', 2.0, 0)), "
            "Layer('L2', None, 3.0, ((10.0, 0.0), (14.0, 0.0), (14.0, 6.0), (10.0, 6.0)), None)))\n"
            "m = compile_program(p, 'b', exportable=True)\n"
            "assert m.n_faces > 0\n"
            "print('trimesh' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
